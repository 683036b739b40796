//! The binary as systemd runs it: SIGHUP re-reads the configuration without stopping the
//! stream (a new pose destination takes over, a broken file is refused and the running
//! configuration stays, a change that needs a restart is named), and under journald
//! (`JOURNAL_STREAM` set) the per-interval status line is off while each state change is
//! still said once on stderr.

#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::io::Read;
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn receiver() -> (UdpSocket, u16) {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let port = rx.local_addr().unwrap().port();
    (rx, port)
}

/// Datagrams that arrive on `rx` within `within`.
fn count_for(rx: &UdpSocket, within: Duration) -> usize {
    let end = Instant::now() + within;
    let mut buf = [0u8; 2048];
    let mut n = 0;
    while Instant::now() < end {
        if rx.recv(&mut buf).is_ok() {
            n += 1;
        }
    }
    n
}

/// Waits until `rx` gets a datagram (at most `limit`).
fn first_within(rx: &UdpSocket, limit: Duration) -> bool {
    let end = Instant::now() + limit;
    let mut buf = [0u8; 2048];
    while Instant::now() < end {
        if rx.recv(&mut buf).is_ok() {
            return true;
        }
    }
    false
}

fn config(udp: u16, seed: u64) -> String {
    format!(
        "[rig]\nseed = {seed}\n[model]\npath = \"off\"\n[output]\nudp = \"127.0.0.1:{udp}\"\n\
         http = \"off\"\ndiscovery = \"off\"\nstatus_interval_secs = 0.25\n"
    )
}

fn signal(pid: u32, name: &str) {
    let ok = Command::new("kill")
        .args([&format!("-{name}"), &pid.to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -{name} {pid}");
}

#[test]
fn sighup_moves_the_stream_refuses_a_broken_file_and_names_what_needs_a_restart() {
    let dir = std::env::temp_dir().join(format!("democap-hup-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("democap.toml");
    let (a, port_a) = receiver();
    let (b, port_b) = receiver();
    std::fs::write(&cfg, config(port_a, 7)).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_democap"))
        .args(["run", "--config"])
        .arg(&cfg)
        .args(["--set-deadline-ms", "2000"])
        .env("JOURNAL_STREAM", "8:12345")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let outcome = std::panic::catch_unwind(|| {
        assert!(
            first_within(&a, Duration::from_secs(30)),
            "no frames on the first port"
        );
        // A new destination.
        std::fs::write(&cfg, config(port_b, 7)).unwrap();
        signal(pid, "HUP");
        assert!(
            first_within(&b, Duration::from_secs(10)),
            "no frames on the new port after SIGHUP"
        );
        count_for(&a, Duration::from_millis(300)); // what was in flight
        assert_eq!(
            count_for(&a, Duration::from_secs(1)),
            0,
            "the old port still gets frames"
        );
        // A broken file: refused, and the stream goes on where it was.
        std::fs::write(&cfg, "[output\nudp = ").unwrap();
        signal(pid, "HUP");
        std::thread::sleep(Duration::from_millis(500));
        // Any frames at all: a loaded CI machine renders the simulated rig at 7-16 sets a
        // second, not 30.
        assert!(
            count_for(&b, Duration::from_secs(1)) >= 3,
            "the stream stopped"
        );
        // A change that needs a restart: named, the rest applied.
        std::fs::write(&cfg, config(port_b, 9)).unwrap();
        signal(pid, "HUP");
        std::thread::sleep(Duration::from_millis(500));
        assert!(
            count_for(&b, Duration::from_secs(1)) >= 3,
            "the stream stopped"
        );
    });
    signal(pid, "TERM");
    let status = child.wait().unwrap();
    let mut stdout = String::new();
    let mut stderr = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut stdout)
        .unwrap();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    if let Err(e) = outcome {
        panic!("{e:?}\nstderr:\n{stderr}");
    }
    assert!(status.success(), "exit {status:?}\n{stderr}");
    let applied = format!("reload applied: udp 127.0.0.1:{port_a} -> 127.0.0.1:{port_b}");
    assert!(stderr.contains(&applied), "{stderr}");
    assert!(
        stderr.contains("reload refused, the running configuration stays")
            && stderr.contains("democap.toml"),
        "{stderr}"
    );
    assert!(
        stderr.contains("needs a restart (systemctl restart democap): rig"),
        "{stderr}"
    );
    // Under journald: no per-interval lines on stdout; the state change said once.
    assert!(
        stdout.trim().is_empty(),
        "status lines under journald:\n{stdout}"
    );
    assert_eq!(
        stderr.matches("state starting -> ok").count(),
        1,
        "{stderr}"
    );
}

#[test]
fn start_up_says_which_cameras_are_on_the_bus() {
    let root = std::env::temp_dir().join(format!("democap-run-sysfs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let dev = root.join("bus/usb/devices/2-1");
    std::fs::create_dir_all(&dev).unwrap();
    for (file, text) in [
        ("idVendor", "8086\n"),
        ("idProduct", "0ad3\n"),
        ("serial", "823112060123\n"),
        ("speed", "5000\n"),
    ] {
        std::fs::write(dev.join(file), text).unwrap();
    }
    let run = |sysfs: &std::path::Path| {
        let out = Command::new(env!("CARGO_BIN_EXE_democap"))
            .args(["run", "--frames", "3", "--model", "off", "--udp", "off"])
            .args(["--http", "off", "--discovery", "off"])
            .env("DEMOCAP_SYSFS", sysfs)
            .output()
            .unwrap();
        assert!(out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let with_camera = run(&root);
    assert!(
        with_camera.contains("1 D415 on the bus (port 2-1 serial 823112060123), not used: --model off streams the simulator's truth"),
        "{with_camera}"
    );
    assert!(
        with_camera.contains("running the simulated rig"),
        "{with_camera}"
    );
    // Asked for the D415s: this one cannot be brought up (uvcvideo has given it no video
    // node), which is said with the camera named, and the box exits 69 rather than pretend.
    let out = Command::new(env!("CARGO_BIN_EXE_democap"))
        .args(["run", "--frames", "3", "--cameras", "d415", "--udp", "off"])
        .args(["--http", "off", "--discovery", "off"])
        .env("DEMOCAP_SYSFS", &root)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(69), "{stderr}");
    assert!(
        stderr.contains(
            "none could be brought up: port 2-1 serial 823112060123: camera at 2-1: no video nodes"
        ),
        "{stderr}"
    );
    // With the simulator's truth the D415s cannot be used, and a bad choice is named.
    for (flags, code, says) in [
        (
            &["--cameras", "d415", "--model", "off"][..],
            78,
            "real cameras need the model",
        ),
        (&["--cameras", "kinect"][..], 78, "rig.cameras = \"kinect\""),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_democap"))
            .args([
                "run",
                "--frames",
                "3",
                "--udp",
                "off",
                "--http",
                "off",
                "--discovery",
                "off",
            ])
            .args(flags)
            .env("DEMOCAP_SYSFS", &root)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(code), "{flags:?}: {stderr}");
        assert!(stderr.contains(says), "{flags:?}: {stderr}");
    }
    let none = run(&root.join("nothing-here"));
    assert!(none.contains("no D415 on the bus"), "{none}");
    std::fs::remove_dir_all(&root).unwrap();
}
