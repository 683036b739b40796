//! Headless behaviour of the loop, in-process on the simulated rig: a configured calibration
//! that does not exist yet is not fatal (the box streams, says it is uncalibrated in the
//! status and flags every frame); the health says each change once (a camera that stalls
//! turns the state degraded); and the simulated status LED blinks the degraded pattern.
//! SIGHUP reloads are tested on the binary (firmware/app/tests/field.rs).

#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::sync::{Arc, Mutex};

use democap::RunArgs;
use democap_core::wire::FLAG_UNCALIBRATED;
use democap_tests::receive;

#[test]
fn without_its_calibration_file_the_box_streams_flagged_and_says_so() {
    // frames, flagged uncalibrated
    let seen = Arc::new(Mutex::new((0u64, 0u64)));
    let s = seen.clone();
    let (port, receiver) = receive(move |d| {
        let mut g = s.lock().unwrap();
        g.0 += 1;
        g.1 += (d.flags & FLAG_UNCALIBRATED != 0) as u64;
    });
    let missing = std::env::temp_dir().join(format!(
        "democap-no-calibration-{}/calibration.toml",
        std::process::id()
    ));
    let args = RunArgs {
        // 2 s at 30 Hz, then camera 2 stalls: each later set waits out the deadline for it.
        frames: Some(110),
        model: "off".into(),
        udp: format!("127.0.0.1:{port}"),
        http: "off".into(),
        discovery: "off".into(),
        calibration: Some(missing.clone()),
        status_interval_secs: 0.5,
        status_led: "sim".into(),
        sim_fault: vec!["cam2:stall@60".into()],
        // Generous, so a loaded machine's slow rendering is not judged a missing camera: a
        // clean-clone CI run on a slow 2-core machine rendered each simulated frame set in
        // 66-104 ms, and at 100 ms the cameras that were streaming went intermittent.
        set_deadline_ms: Some(300.0),
        ..RunArgs::default()
    };
    let report = democap::run::run_with_report(&args).unwrap();
    receiver.join().unwrap();
    let (frames, uncalibrated) = *seen.lock().unwrap();
    assert_eq!(frames, 110, "every frame set was sent");
    assert_eq!(uncalibrated, frames, "every frame is flagged uncalibrated");
    let said = &report.state_changes;
    assert_eq!(
        said.iter()
            .filter(|l| l.starts_with("state "))
            .collect::<Vec<_>>(),
        [
            "state starting -> degraded (uncalibrated)",
            "state degraded -> degraded (camera missing, uncalibrated)"
        ],
        "{said:#?}"
    );
    assert!(
        said.iter()
            .any(|l| l.starts_with("camera 2 (") && l.contains("-> missing")),
        "{said:#?}"
    );
    // The other cameras were said once, when they started streaming, and never again.
    for cam in [0, 1, 3] {
        let lines = said
            .iter()
            .filter(|l| l.starts_with(&format!("camera {cam} (")))
            .count();
        assert_eq!(lines, 1, "camera {cam}: {said:#?}");
    }
    // Degraded blinks at 1 Hz: 2 switches a second over the 15-20 s of the run (50 stalled
    // sets wait out 300 ms each); steady (ok) would be 1.
    assert!(
        report.led_switches >= 8,
        "{} LED switches",
        report.led_switches
    );
}
