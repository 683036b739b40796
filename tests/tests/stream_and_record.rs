//! The simulated box streams pose frames over loopback; the host receiver records them and
//! exports all four formats; independent readers (ezc3d, the `bvh` package, the Python
//! standard library, via tools/python/check_exports.py) read each back within 0.1 mm.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use democap::RunArgs;
use democap_tools::recv::{Format, RecvOptions, bind, receive};

#[test]
fn box_to_receiver_to_four_formats_and_back() {
    let socket = bind("127.0.0.1:0".parse().unwrap(), None).unwrap();
    let port = socket.local_addr().unwrap().port();
    let frames = 45;
    let out = std::env::temp_dir().join(format!("democap-e2e-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let box_thread = std::thread::spawn(move || {
        democap::run::run(&RunArgs {
            frames: Some(frames),
            fast: true,
            udp: format!("127.0.0.1:{port}"),
            http: "off".into(),
            discovery: "off".into(),
            status_interval_secs: 10.0,
            // The stream and export path with the simulator's truth (exact, flagged).
            model: "off".into(),
            // Every set complete even where the simulated cameras render slowly (qemu):
            // this tests the stream, not the deadline (tests/tests/camera_faults.rs does).
            set_deadline_ms: Some(2000.0),
            ..RunArgs::default()
        })
    });
    let prefix = out.join("take");
    let summary = receive(
        &socket,
        &RecvOptions {
            listen: socket.local_addr().unwrap(),
            group: None,
            record_prefix: Some(prefix.clone()),
            formats: vec![Format::Csv, Format::Trc, Format::Bvh, Format::C3d],
            frames: Some(frames),
            seconds: Some(60.0),
            idle_secs: 5.0,
            live: false,
            rate_hz: 30.0,
            stop: Arc::new(AtomicBool::new(false)),
        },
    )
    .unwrap();
    box_thread.join().unwrap().unwrap();
    assert_eq!(summary.received, frames);
    assert_eq!(summary.missed, 0);
    assert_eq!(summary.rejected, 0);
    assert!(summary.simulated_truth);
    let s = &summary.samples[10];
    assert!(s.markers.iter().all(|m| m.is_finite()));
    assert!(s.joints[4].y > 1200.0, "head at {}", s.joints[4]);
    for ext in ["dmcp", "csv", "trc", "bvh", "c3d"] {
        assert!(prefix.with_extension(ext).exists(), "{ext} missing");
    }
    // Our own BVH reader reads the export too (FK back to the recorded joints).
    let bvh = democap_sim::bvh::Bvh::read(&prefix.with_extension("bvh")).unwrap();
    assert_eq!(bvh.frame_count() as u64, frames);
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    assert!(
        python.exists(),
        "{} missing: run tools/setup.sh (it installs the independent readers)",
        python.display()
    );
    let check = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/python/check_exports.py");
    let result = Command::new(python)
        .arg(check)
        .arg(&prefix)
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&result.stdout);
    println!("{report}{}", String::from_utf8_lossy(&result.stderr));
    assert!(result.status.success(), "read-back failed:\n{report}");
    assert_eq!(report.matches(" ok").count(), 6, "{report}");
    let _ = std::fs::remove_dir_all(&out);
}
