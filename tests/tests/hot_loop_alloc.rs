//! The whole hot loop allocation-free: `democap run` on the simulated rig with the shipped
//! int8 model, in-process, for 10,000 frame sets after warm-up, with the binary's global
//! allocator (`democap::alloc::CountingAllocator`). The camera, capture and solve threads
//! count every allocation after their warm-up and must make none. Inside the model call,
//! tract's `run()` allocates its per-node tensors; the allocator serves those from the pool
//! reserved at start-up, so the system allocator sees none of them either: the test asserts zero system
//! allocations per model call, the same number of pool blocks on every call, and a pool that
//! stops growing at warm-up. The once-per-interval status report (strings for the status
//! line and `/status`) is outside the counted per-frame path.
//!
//! The same run checks that the loop streams: a UDP receiver on this thread decodes the
//! pose frames and finds solved, labelled markers and joints with latency stamps. Shorter
//! runs then hold the int8 model on two view threads, the fp32 model (what `--model
//! auto` runs on a host where tract's int8 kernel is slow) and a `--lockstep` run to the
//! same rules.

#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::net::UdpSocket;
use std::sync::atomic::Ordering;
use std::time::Duration;

use democap::RunArgs;
use democap::hot::{CountingAllocator, HOT_ALLOCATIONS, MODEL_ALLOCATIONS};
use democap_core::wire::{FLAG_NOT_SOLVED, FLAG_SIMULATED_TRUTH, decode};
use democap_tests::{FP32_MODEL, INT8_MODEL};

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
        // The int8 model itself, not what `--model auto` would pick on a host where tract's
        // int8 kernel is slow (it may run the fp32 file there).
        model: INT8_MODEL.into(),
        fast: true,
        udp: format!("127.0.0.1:{port}"),
        http: "off".into(),
        discovery: "off".into(),
        status_interval_secs: 5.0,
        // Sets complete even on a loaded machine (the deadline path is camera_faults.rs's).
        set_deadline_ms: Some(2000.0),
        ..RunArgs::default()
    };
    let before_hot = HOT_ALLOCATIONS.load(Ordering::Relaxed);
    let report = democap::run::run_with_report(&args).unwrap();
    let hot = HOT_ALLOCATIONS.load(Ordering::Relaxed) - before_hot;
    let model = MODEL_ALLOCATIONS.load(Ordering::Relaxed);
    let (frames, solved, with_markers, stamped) = receiver.join().unwrap();
    println!(
        "{report:#?}\nhot-path allocations: {hot}; inside the model: {model} from the system in all, {:?} per call, {:?} pool blocks per call, {} KiB of the pool carved; received {frames} frames, {solved} solved",
        report.model_allocations_per_call,
        report.model_pool_allocations_per_call,
        report.model_pool_carved_bytes / 1024
    );
    assert_eq!(
        report.frame_sets,
        democap::run::WARM_UP_FRAMES + COUNTED_FRAME_SETS
    );
    assert_eq!(
        hot, 0,
        "the capture and solve threads allocated {hot} times after warm-up"
    );
    assert_eq!(
        report.model_allocations_per_call,
        (0, 0),
        "model calls reached the system allocator"
    );
    let (lo, hi) = report.model_pool_allocations_per_call;
    assert_eq!(lo, hi, "pool allocations per model call vary: {lo}..{hi}");
    assert!(lo > 0, "the model call took nothing from the pool");
    assert!(report.model_pool_carved_bytes > 0);
    assert_eq!(
        report.model_pool_carved_bytes, report.model_pool_carved_bytes_at_warm_up,
        "the model pool grew after warm-up"
    );
    // Every frame set is either solved, not solved (flagged) or dropped (counted).
    assert_eq!(report.emitted + report.dropped_oldest, report.frame_sets);
    assert_eq!(report.solved + report.not_solved, report.emitted);
    // Enough model calls after warm-up (the per-call counts and the hot role start at the
    // WARM_UP_FRAMES-th solved set) for the counts to mean something. How many of the sets
    // the model keeps up with is the machine's speed, not this test's subject: 201 of the
    // 10,100 on session 22's development machine, whose tract int8 calls took 1.25 s each
    // beside the rendering cameras (docs/benchmarks.md), thousands on earlier ones.
    assert!(
        report.solved >= democap::run::WARM_UP_FRAMES + 30,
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

    // The same with the two views on two threads (the back view's thread allocates only
    // inside model calls, from the pool): a shorter run, long enough for calls after
    // warm-up on a slow machine (57 solved in 2,100 sets on session 22's).
    let args = RunArgs {
        frames: Some(democap::run::WARM_UP_FRAMES + 6_000),
        // The int8 model itself, not what `--model auto` would pick on a host where tract's
        // int8 kernel is slow (it may run the fp32 file there).
        model: INT8_MODEL.into(),
        view_threads: 2,
        udp: "off".into(),
        ..args
    };
    let report = run_allocating_only_in_model_calls_from_the_pool("two view threads", &args);
    // Two threads share the pool's free lists, so how many blocks of one size are live at
    // once depends on how their calls interleave, and a new peak can carve a block after
    // warm-up (0 bytes in some runs, 135 KB of 10.4 MB in one of session 23's: a share of
    // the pool is no bound). The bound: of each block size, the two threads together hold
    // at most their two own peaks, added; each thread has run its call (the same
    // allocations every time) before warm-up ends, so the pool carved by then holds at least
    // the larger of the two peaks of each size, and the pool can never need more than twice
    // what it carved by the end of warm-up. It never reaches the system allocator (above);
    // the one-thread run above asserts that the pool does not grow at all.
    let growth = report.model_pool_carved_bytes - report.model_pool_carved_bytes_at_warm_up;
    println!(
        "two view threads: pool carved {} KiB at warm-up, +{growth} bytes after",
        report.model_pool_carved_bytes_at_warm_up / 1024
    );
    assert!(
        report.model_pool_carved_bytes <= 2 * report.model_pool_carved_bytes_at_warm_up,
        "two view threads: the pool grew by {growth} bytes after warm-up, past twice its {} \
         bytes then",
        report.model_pool_carved_bytes_at_warm_up
    );
    assert!(
        report.solved >= democap::run::WARM_UP_FRAMES + 10,
        "only {} solved",
        report.solved
    );
    assert_eq!(report.not_solved, 0);

    // The fp32 model, on one thread: what `--model auto` runs where tract's int8 kernel is
    // slow on the host, held to the same rules (its calls take about 16 ms here, so a
    // shorter run still solves thousands of sets).
    let args = RunArgs {
        frames: Some(democap::run::WARM_UP_FRAMES + 3_000),
        model: FP32_MODEL.into(),
        view_threads: 1,
        ..args
    };
    let report = run_allocating_only_in_model_calls_from_the_pool("fp32", &args);
    assert_eq!(
        report.model_pool_carved_bytes, report.model_pool_carved_bytes_at_warm_up,
        "fp32: the model pool grew after warm-up"
    );
    assert!(
        report.solved >= democap::run::WARM_UP_FRAMES + 30,
        "fp32: only {} solved",
        report.solved
    );
    assert_eq!(report.not_solved, 0);

    // `--lockstep` (capture waits for every camera and for a free box on the way to the
    // solve thread, tools/loop-eval.sh's mode): the waiting allocates nothing either, and
    // every set is solved.
    let sets = democap::run::WARM_UP_FRAMES + 200;
    let args = RunArgs {
        frames: Some(sets),
        lockstep: true,
        fast: false,
        set_deadline_ms: None,
        ..args
    };
    let report = run_allocating_only_in_model_calls_from_the_pool("lockstep", &args);
    assert_eq!(report.solved, sets);
    assert_eq!(report.dropped_oldest, 0);
    assert_eq!(report.incomplete_sets, 0);
}

/// Runs `args` and asserts what every shorter run asserts: no allocation on the hot path, none
/// of the model's calls reaching the system allocator, the same number of pool blocks on
/// every call. Returns the report for the run's own checks.
fn run_allocating_only_in_model_calls_from_the_pool(
    label: &str,
    args: &RunArgs,
) -> democap::run::RunReport {
    let before_hot = HOT_ALLOCATIONS.load(Ordering::Relaxed);
    let before_model = MODEL_ALLOCATIONS.load(Ordering::Relaxed);
    let report = democap::run::run_with_report(args).unwrap();
    let hot = HOT_ALLOCATIONS.load(Ordering::Relaxed) - before_hot;
    println!(
        "{label}: hot-path allocations {hot}, model from the system {:?} per call, pool {:?} per call, {} solved",
        report.model_allocations_per_call, report.model_pool_allocations_per_call, report.solved
    );
    assert_eq!(hot, 0, "{label}: {hot} hot-path allocations");
    assert_eq!(report.model_allocations_per_call, (0, 0), "{label}");
    assert_eq!(
        MODEL_ALLOCATIONS.load(Ordering::Relaxed),
        before_model,
        "{label}: model calls reached the system allocator"
    );
    let (lo, hi) = report.model_pool_allocations_per_call;
    assert_eq!(
        lo, hi,
        "{label}: pool allocations per call vary: {lo}..{hi}"
    );
    assert!(lo > 0, "{label}: the model call took nothing from the pool");
    report
}
