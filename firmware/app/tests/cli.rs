//! The binary as a user runs it: the simulated rig streams status, bad input exits with the
//! code and message that name the problem.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::process::Command;

fn democap() -> Command {
    Command::new(env!("CARGO_BIN_EXE_democap"))
}

#[test]
fn run_on_the_simulated_rig_prints_status_and_exits_0() {
    let out = democap()
        .args([
            "run",
            "--frames",
            "40",
            "--fast",
            "--status-interval-secs",
            "0.2",
            // Not the default ports: a box running on this machine must not fail the test.
            "--udp",
            "off",
            "--http",
            "off",
            "--discovery",
            "off",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "exit {:?}: {stderr}", out.status);
    assert!(stderr.contains("simulated rig"), "{stderr}");
    assert!(stderr.contains("stopped after 40 frame sets"), "{stderr}");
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
fn a_bad_rig_file_exits_78_naming_the_key() {
    let dir = std::env::temp_dir().join(format!("democap-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("rig.toml");
    let text = democap_sim::config::DEFAULT_RIG_TOML.replace("fx = 640.0", "fx = -1.0");
    std::fs::write(&path, text).unwrap();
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
}
