//! The whole hot loop allocation-free: `democap run` on the simulated rig with the shipped
//! int8 model, in-process, for 10,000 frame sets after warm-up, with a counting global
//! allocator. The capture and solve threads count every allocation after their warm-up;
//! allocations inside the model call (tract's `run()`) are counted apart and must be the
//! same number on every call (no growth). The once-per-interval status report (strings for
//! the status line and `/status`) is outside the counted per-frame path.
//!
//! The same run checks that the loop streams: a UDP receiver on this thread decodes the
//! pose frames and finds solved, labelled markers and joints with latency stamps.

#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::net::UdpSocket;
use std::sync::atomic::Ordering;
use std::time::Duration;

use democap::RunArgs;
use democap::hot::{CountingAllocator, HOT_ALLOCATIONS, MODEL_ALLOCATIONS};
use democap_core::wire::{FLAG_NOT_SOLVED, FLAG_SIMULATED_TRUTH, decode};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

const COUNTED_FRAME_SETS: u64 = 10_000;

#[test]
fn ten_thousand_frame_sets_with_the_model_allocate_nothing_outside_it() {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let port = rx.local_addr().unwrap().port();
    let receiver = std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        let (mut frames, mut solved, mut with_markers, mut stamped) = (0u64, 0u64, 0u64, 0u64);
        while let Ok(n) = rx.recv(&mut buf) {
            let Ok(d) = decode(&buf[..n]) else { continue };
            let (flags, frame) = (d.flags, d.frame);
            frames += 1;
            if flags & FLAG_NOT_SOLVED == 0 && flags & FLAG_SIMULATED_TRUTH == 0 {
                solved += 1;
                if frame.markers.len() == 53 && frame.joints.len() == 19 {
                    with_markers += 1;
                }
            }
            let s = frame.stamps;
            if s.trigger_nanos > 0
                && s.last_frame_offset_nanos <= s.solved_offset_nanos
                && s.solved_offset_nanos <= s.sent_offset_nanos
            {
                stamped += 1;
            }
        }
        (frames, solved, with_markers, stamped)
    });
    let args = RunArgs {
        frames: Some(democap::run::WARM_UP_FRAMES + COUNTED_FRAME_SETS),
        fast: true,
        udp: format!("127.0.0.1:{port}"),
        http: "off".into(),
        discovery: "off".into(),
        status_interval_secs: 5.0,
        ..RunArgs::default()
    };
    let before_hot = HOT_ALLOCATIONS.load(Ordering::Relaxed);
    let report = democap::run::run_with_report(&args).unwrap();
    let hot = HOT_ALLOCATIONS.load(Ordering::Relaxed) - before_hot;
    let model = MODEL_ALLOCATIONS.load(Ordering::Relaxed);
    let (frames, solved, with_markers, stamped) = receiver.join().unwrap();
    println!(
        "{report:#?}\nhot-path allocations: {hot}; inside the model: {model} in all, {:?} per call; received {frames} frames, {solved} solved",
        report.model_allocations_per_call
    );
    assert_eq!(
        report.frame_sets,
        democap::run::WARM_UP_FRAMES + COUNTED_FRAME_SETS
    );
    assert_eq!(
        hot, 0,
        "the capture and solve threads allocated {hot} times after warm-up"
    );
    let (lo, hi) = report.model_allocations_per_call;
    assert_eq!(lo, hi, "allocations per model call vary: {lo}..{hi}");
    // Every frame set is either solved, not solved (flagged) or dropped (counted).
    assert_eq!(report.emitted + report.dropped_oldest, report.frame_sets);
    assert_eq!(report.solved + report.not_solved, report.emitted);
    assert!(
        report.solved >= 1000,
        "only {} frame sets solved",
        report.solved
    );
    assert!(
        frames >= report.emitted * 9 / 10,
        "received {frames} of {}",
        report.emitted
    );
    assert!(solved >= report.solved * 9 / 10);
    assert_eq!(
        with_markers, solved,
        "a solved frame without 53 markers and 19 joints"
    );
    assert_eq!(stamped, frames, "a frame with out-of-order latency stamps");
}
