//! The binary as a user runs it: the simulated rig streams status, bad input exits with the
//! code and message that name the problem.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::process::Command;
use std::sync::{PoisonError, RwLock, RwLockReadGuard, RwLockWriteGuard};

/// The tests here spawn the binary and share this machine's two cores. The simulated selftest
/// judges its cameras' frames against the trigger pulses, which a process competing for the
/// cores makes them miss (seen in a clean-clone run: 47 of 61 frames on their pulse), so it
/// runs alone (`alone`) and the others beside each other (`shared`).
static CORES: RwLock<()> = RwLock::new(());

fn shared() -> RwLockReadGuard<'static, ()> {
    CORES.read().unwrap_or_else(PoisonError::into_inner)
}

fn alone() -> RwLockWriteGuard<'static, ()> {
    CORES.write().unwrap_or_else(PoisonError::into_inner)
}

fn democap() -> Command {
    Command::new(env!("CARGO_BIN_EXE_democap"))
}

/// The default rig file with `from` replaced by `to`, written as `rig.toml` in a fresh
/// folder named for `tag`: (the folder, the file).
fn rig_file_with(tag: &str, from: &str, to: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("democap-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("rig.toml");
    let text = democap_sim::config::DEFAULT_RIG_TOML.replace(from, to);
    assert_ne!(
        text,
        democap_sim::config::DEFAULT_RIG_TOML,
        "no {from:?} in the rig"
    );
    std::fs::write(&path, text).unwrap();
    (dir, path)
}

/// `democap run --frames FRAMES --fast` on the simulated rig, every frame set complete and
/// nothing sent, with `extra` arguments.
fn run_quietly(frames: &str, extra: &[&std::ffi::OsStr]) -> std::process::Output {
    democap()
        .args(["run", "--frames", frames, "--fast"])
        // Every frame set complete even on a loaded machine: these check what the box says,
        // not the set deadline (tests/tests/camera_faults.rs does).
        .args(["--set-deadline-ms", "2000"])
        // Not the default ports: a box running on this machine must not fail the test.
        .args(["--udp", "off", "--http", "off", "--discovery", "off"])
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn run_on_the_simulated_rig_prints_status_and_exits_0() {
    let _cores = shared();
    let out = run_quietly("40", &["--status-interval-secs".as_ref(), "0.2".as_ref()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "exit {:?}: {stderr}", out.status);
    assert!(stderr.contains("simulated rig"), "{stderr}");
    assert!(stderr.contains("stopped after 40 frame sets"), "{stderr}");
    // At the simulated rig's 30 Hz the refinement's settings are the configured ones.
    assert!(!stderr.contains("refinement at"), "{stderr}");
    let last = stdout.lines().last().unwrap_or_default();
    assert!(last.contains("recall="), "{stdout}");
    // The recall printed is a real measurement of the live pipeline.
    let recall: f64 = last
        .split("recall=")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap();
    assert!(recall > 0.7 && recall <= 1.0, "{last}");
}

#[test]
fn a_90_hz_rig_has_the_refinement_keep_its_settings_in_seconds() {
    let _cores = shared();
    let (dir, path) = rig_file_with("cli90", "frame_rate_hz = 30", "frame_rate_hz = 90");
    let out = run_quietly("3", &["--rig".as_ref(), path.as_os_str()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "exit {:?}: {stderr}", out.status);
    // Step 0's gains for 90 Hz (democap_core::refine::alpha_beta_at of 0.7 / 0.3), a camera
    // lost after a third of a second.
    assert!(
        stderr.contains("refinement at 90 Hz")
            && stderr.contains("alpha 0.331 beta 0.049")
            && stderr.contains("a camera lost after 30 sets"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_rig_file_exits_78_naming_the_key() {
    let _cores = shared();
    let (dir, path) = rig_file_with("cli", "fx = 640.0", "fx = -1.0");
    let out = democap()
        .args(["run", "--frames", "1", "--rig"])
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{stderr}");
    assert!(
        stderr.contains("rig.toml") && stderr.contains("mode"),
        "{stderr}"
    );
    let out = democap()
        .args(["run", "--rig", "/nonexistent/rig.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(66));
    let out = democap().args(["run", "--frames", "x"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn calibrate_then_run_with_the_calibration_and_refuse_other_cameras() {
    let _cores = shared();
    let dir = std::env::temp_dir().join(format!("democap-calib-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cal = dir.join("calibration.toml");
    let out = democap()
        .args(["calibrate", "--out"])
        .arg(&cal)
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(report.matches("| SIM-").count(), 4, "{report}");
    assert!(report.contains("| A |"), "{report}");
    let out = democap()
        .args([
            "run", "--frames", "20", "--fast", "--udp", "off", "--http", "off",
        ])
        .args(["--discovery", "off", "--calibration"])
        .arg(&cal)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("using calibration"), "{stderr}");
    assert!(!stderr.contains("moved: recalibrate"), "{stderr}");
    // A calibration made with other cameras is refused, naming the camera.
    let other = dir.join("other.toml");
    let text = std::fs::read_to_string(&cal)
        .unwrap()
        .replace("SIM-2", "842412345678");
    std::fs::write(&other, text).unwrap();
    let out = democap()
        .args(["run", "--frames", "1", "--calibration"])
        .arg(&other)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{stderr}");
    assert!(
        stderr.contains("camera 2") && stderr.contains("recalibrate"),
        "{stderr}"
    );
    // Equal wand spacings are refused before any waving.
    let objects = dir.join("objects.toml");
    std::fs::write(
        &objects,
        "[wand]\na_to_middle_mm = 250.0\nmiddle_to_b_mm = 250.0\n[lframe]\nx_arm_mm = 400.0\nz_arm_mm = 600.0\nmarker_radius_mm = 7.0\n",
    )
    .unwrap();
    let out = democap()
        .args(["calibrate", "--objects"])
        .arg(&objects)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
    assert!(String::from_utf8_lossy(&out.stderr).contains("ends apart"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn devices_with_none_present_says_so_and_exits_0() {
    let _cores = shared();
    let empty = std::env::temp_dir().join(format!("democap-nosys-{}", std::process::id()));
    let out = democap()
        .arg("devices")
        .env("DEMOCAP_SYSFS", &empty)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    assert!(stdout.contains("no D415 found"), "{stdout}");
    assert!(
        stdout.contains("trigger line 17 (header pin 11)"),
        "{stdout}"
    );
    let out = democap()
        .args(["devices", "--profile", "rpi4"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
}

#[test]
fn devices_names_what_it_cannot_read_of_a_camera_and_goes_on() {
    let _cores = shared();
    // A D415 in a fake sysfs whose video node does not exist (uvcvideo gone mid-listing).
    let sys = std::env::temp_dir().join(format!("democap-sys-dev-{}", std::process::id()));
    let d = sys.join("bus/usb/devices/2-1");
    std::fs::create_dir_all(d.join("2-1:1.0/video4linux/video97")).unwrap();
    for (f, v) in [
        ("idVendor", "8086"),
        ("idProduct", "0ad3"),
        ("serial", "843112070123"),
        ("speed", "5000"),
    ] {
        std::fs::write(d.join(f), format!("{v}\n")).unwrap();
    }
    let out = democap()
        .arg("devices")
        .env("DEMOCAP_SYSFS", &sys)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(
        stdout.contains(
            "camera 0: port 2-1 serial 843112070123 USB3 (5000 Mbit/s) nodes /dev/video97"
        ),
        "{stdout}"
    );
    assert!(
        stdout.contains("camera 0: nodes: /dev/video97: open:"),
        "{stdout}"
    );
    assert!(stdout.contains("board Raspberry Pi 5"), "{stdout}");
    let _ = std::fs::remove_dir_all(&sys);
}

#[test]
fn selftest_without_cameras_says_so_and_exits_69_and_passes_on_the_simulated_rig() {
    let _cores = alone();
    let empty = std::env::temp_dir().join(format!("democap-nosys-st-{}", std::process::id()));
    let out = democap()
        .arg("selftest")
        .env("DEMOCAP_SYSFS", &empty)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(69), "{stderr}");
    assert!(stderr.contains("no D415 found"), "{stderr}");
    assert!(stderr.contains("democap selftest --sim"), "{stderr}");
    // The same checks on the simulated rig: every camera reported, and a pass. A 150 ms set
    // deadline, as in tests/tests/camera_faults.rs: the simulated cameras render on the CPU,
    // and with the default 27 ms, on a 2-core machine with nothing else running, half their
    // frames missed their pulse once (a clean-clone run: 22-37 of 61 on their pulse).
    let out = democap()
        .args([
            "selftest",
            "--sim",
            "--seconds",
            "2",
            "--set-deadline-ms",
            "150",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(stdout.matches("markers per frame").count(), 4, "{stdout}");
    assert!(stdout.contains("selftest: passed"), "{stdout}");
    // A bad mode is refused by name.
    let out = democap()
        .args(["selftest", "--fps", "45"])
        .env("DEMOCAP_SYSFS", &empty)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a D415 depth mode"));
}

/// `democap run --frames 1 --config FILE` with `text` in FILE (plus `extra` arguments):
/// (exit code, stderr).
fn run_with_config(cfg: &std::path::Path, text: &str, extra: &[&str]) -> (Option<i32>, String) {
    std::fs::write(cfg, text).unwrap();
    let out = democap()
        .args(["run", "--frames", "1", "--config"])
        .arg(cfg)
        .args(extra)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

const QUIET: &str = "[output]\nudp = \"off\"\nhttp = \"off\"\ndiscovery = \"off\"\n";

#[test]
fn a_config_file_with_an_unknown_key_or_a_bad_model_is_refused_by_name() {
    let _cores = shared();
    let dir = std::env::temp_dir().join(format!("democap-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("democap.toml");

    let (code, stderr) =
        run_with_config(&cfg, &format!("{QUIET}[model]\npathh = \"x.onnx\"\n"), &[]);
    assert_eq!(code, Some(78), "{stderr}");
    assert!(
        stderr.contains("pathh") && stderr.contains("democap.toml"),
        "{stderr}"
    );

    let (code, stderr) = run_with_config(&cfg, "[scheduling]\npriority = 120\n", &[]);
    assert_eq!(code, Some(78), "{stderr}");
    assert!(stderr.contains("priority"), "{stderr}");

    // A missing model file: 66, naming it.
    let missing = dir.join("missing.onnx");
    let text = format!("{QUIET}[model]\npath = \"{}\"\n", missing.display());
    let (code, stderr) = run_with_config(&cfg, &text, &[]);
    assert_eq!(code, Some(66), "{stderr}");
    assert!(stderr.contains("missing.onnx"), "{stderr}");

    // A corrupt model file: 78, naming it; a wrong checksum: 78.
    let corrupt = dir.join("corrupt.onnx");
    std::fs::write(&corrupt, b"not a model").unwrap();
    let corrupt_arg = corrupt.display().to_string();
    let (code, stderr) = run_with_config(&cfg, QUIET, &["--model", &corrupt_arg]);
    assert_eq!(code, Some(78), "{stderr}");
    assert!(stderr.contains("corrupt.onnx"), "{stderr}");
    let (code, stderr) = run_with_config(&cfg, QUIET, &["--model-sha256", &"ab".repeat(32)]);
    assert_eq!(code, Some(78), "{stderr}");
    assert!(stderr.contains("SHA-256"), "{stderr}");

    // A good file runs: the config's rig seed, model and outputs are used.
    let text = format!(
        "{QUIET}status_interval_secs = 0.1\n[rig]\nseed = 3\nnoise = false\n[model]\npath = \"off\"\n"
    );
    let (code, stderr) = run_with_config(&cfg, &text, &["--fast"]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(stderr.contains("seed 3"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn under_systemd_it_says_ready_feeds_the_watchdog_and_says_stopping() {
    let _cores = shared();
    use std::os::unix::net::UnixDatagram;
    let dir = std::env::temp_dir().join(format!("democap-sd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("notify");
    let _ = std::fs::remove_file(&path);
    let rx = UnixDatagram::bind(&path).unwrap();
    rx.set_read_timeout(Some(std::time::Duration::from_secs(30)))
        .unwrap();
    // Read as systemd does, while the box runs (a datagram socket queues only a few).
    let reader = std::thread::spawn(move || {
        let mut said = Vec::new();
        let mut buf = [0u8; 512];
        while let Ok(n) = rx.recv(&mut buf) {
            let m = String::from_utf8_lossy(&buf[..n]).into_owned();
            let last = m == "STOPPING=1";
            said.push(m);
            if last {
                break;
            }
        }
        said
    });
    let out = democap()
        .args([
            "run",
            "--frames",
            "90",
            "--model",
            "off",
            "--udp",
            "off",
            "--http",
            "off",
            "--discovery",
            "off",
        ])
        .env("NOTIFY_SOCKET", &path)
        // A 0.4 s watchdog: WATCHDOG=1 every 0.2 s over the 3 s run.
        .env("WATCHDOG_USEC", "400000")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let said = reader.join().unwrap();
    assert_eq!(
        said.first().map(String::as_str),
        Some("READY=1"),
        "{said:?}"
    );
    assert!(
        said.iter().any(|m| m.starts_with("STATUS=streaming")),
        "{said:?}"
    );
    let pings = said.iter().filter(|m| *m == "WATCHDOG=1").count();
    assert!(pings >= 5, "{pings} watchdog pings in a 3 s run: {said:?}");
    assert_eq!(
        said.last().map(String::as_str),
        Some("STOPPING=1"),
        "{said:?}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
