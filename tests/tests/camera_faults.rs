//! A stalled camera and a late camera never hold the loop up: each frame set waits for its
//! cameras until its deadline, then goes on without the ones that have nothing for it,
//! flagged incomplete with those cameras marked in the frame; a late camera's frames are
//! dropped as late when they finally arrive, and the other cameras' data still flows. A
//! model call that fails costs that one frame: sent flagged not solved, counted, and the
//! next frame is solved again. A camera unplugged mid-run is marked lost in every frame
//! while it is gone, said once in the log, and rejoins without a restart.

#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::sync::{Arc, Mutex};

use democap::RunArgs;
use democap_core::wire::{FLAG_INCOMPLETE, FLAG_NOT_SOLVED};
use democap_tests::{INT8_MODEL, receive};

const SETS: u64 = 100;

/// The two loop runs take the same cores; one at a time keeps their timing honest.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn a_stalled_and_a_late_camera_are_marked_and_never_block_the_loop() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // frames, incomplete, camera 2 late, camera 1 late, camera 0 ok
    let counts = Arc::new(Mutex::new([0u64; 5]));
    let c = counts.clone();
    let (port, receiver) = receive(move |d| {
        let status = |id: u8| d.frame.cameras.iter().find(|c| c.camera_id == id);
        let mut n = c.lock().unwrap();
        n[0] += 1;
        n[1] += (d.flags & FLAG_INCOMPLETE != 0) as u64;
        n[2] += status(2).is_some_and(|c| c.status == 1) as u64;
        n[3] += status(1).is_some_and(|c| c.status == 1) as u64;
        n[4] += status(0).is_some_and(|c| c.status == 0 && c.observations > 0) as u64;
    });
    let args = RunArgs {
        frames: Some(SETS),
        fast: true,
        model: "off".into(),
        udp: format!("127.0.0.1:{port}"),
        http: "off".into(),
        discovery: "off".into(),
        // Long enough for the healthy simulated cameras to render even on a loaded machine.
        set_deadline_ms: Some(200.0),
        // Camera 2 stops after 20 frames; every frame of camera 1 arrives 400 ms late, after
        // its set's deadline.
        sim_fault: vec!["cam2:stall@20".into(), "cam1:late=400".into()],
        status_interval_secs: 60.0,
        ..RunArgs::default()
    };
    let report = democap::run::run_with_report(&args).unwrap();
    receiver.join().unwrap();
    let [frames, incomplete, cam2_late, cam1_late, cam0_ok] = *counts.lock().unwrap();
    println!(
        "{report:#?}\nreceived {frames}: {incomplete} incomplete, camera 2 late in {cam2_late}, camera 1 in {cam1_late}, camera 0 ok in {cam0_ok}"
    );
    // Every set was assembled and sent: the loop did not wait on the stalled camera.
    assert_eq!(report.frame_sets, SETS);
    assert_eq!(report.emitted, SETS);
    assert!(frames >= SETS * 9 / 10, "received {frames} of {SETS}");
    // Camera 2: missing from every set after its stall.
    assert!(report.camera_missing[2] >= SETS - 20 - 5, "{report:?}");
    assert!(cam2_late >= (SETS - 25) * 9 / 10);
    // Camera 1: never in time, and its frames counted late when they come.
    assert!(report.camera_missing[1] >= SETS * 9 / 10, "{report:?}");
    // It sleeps through pulses while late, so about one frame in two reaches the host.
    assert!(report.camera_late[1] >= SETS / 4, "{report:?}");
    assert!(cam1_late >= SETS * 8 / 10);
    // The healthy cameras still deliver, and the sets carry their data.
    assert!(report.camera_missing[0] < SETS / 10, "{report:?}");
    assert!(cam0_ok >= SETS * 8 / 10);
    assert!(report.incomplete_sets >= SETS * 9 / 10);
    assert!(incomplete >= frames * 9 / 10);
}

#[test]
fn a_failing_model_call_is_flagged_counted_and_the_loop_goes_on() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // solved, not solved
    let counts = Arc::new(Mutex::new([0u64; 2]));
    let c = counts.clone();
    let (port, receiver) = receive(move |d| {
        let mut n = c.lock().unwrap();
        if d.flags & FLAG_NOT_SOLVED != 0 {
            assert!(d.frame.markers.is_empty() && d.frame.joints.is_empty());
            n[1] += 1;
        } else {
            assert_eq!(d.frame.markers.len(), 53);
            n[0] += 1;
        }
    });
    // How many model calls fit in the run depends on the machine: the int8 model's calls
    // took 0.95 s each on one 2-core development machine beside the four rendering camera
    // threads (and far less on others), so the run is long enough for several calls there,
    // and the checks below need a whole cycle of four calls, not a call rate.
    let args = RunArgs {
        frames: Some(300),
        // The int8 model itself, not what `--model auto` would pick on a host where tract's
        // int8 kernel is slow (it may run the fp32 file there).
        model: INT8_MODEL.into(),
        // Every set complete, so that only the failed calls are not solved.
        set_deadline_ms: Some(2000.0),
        udp: format!("127.0.0.1:{port}"),
        http: "off".into(),
        discovery: "off".into(),
        sim_fault: vec!["model:fail-every=4".into()],
        status_interval_secs: 60.0,
        ..RunArgs::default()
    };
    let report = democap::run::run_with_report(&args).unwrap();
    receiver.join().unwrap();
    let [solved, not_solved] = *counts.lock().unwrap();
    println!("{report:#?}\nreceived {solved} solved, {not_solved} not solved");
    assert_eq!(report.frame_sets, 300);
    assert_eq!(report.emitted + report.dropped_oldest, 300);
    assert_eq!(report.solved + report.not_solved, report.emitted);
    // At least one failed call, and the loop went on: with every 4th call failing, a 4th
    // solved call comes after the first failed one.
    assert!(report.model_failures >= 1, "{report:?}");
    assert!(report.solved >= 4, "{report:?}");
    // Every 4th call failed, and only those.
    let calls = report.solved + report.model_failures;
    assert!(
        report.model_failures >= (calls / 4).saturating_sub(1)
            && report.model_failures <= calls / 4 + 1,
        "{report:?}"
    );
    assert_eq!(report.not_solved, report.model_failures, "{report:?}");
    assert!(not_solved >= report.model_failures * 9 / 10);
    assert!(solved >= report.solved * 9 / 10);
}

#[test]
fn a_camera_unplugged_mid_run_is_lost_then_rejoins_without_a_restart() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    const SETS: u64 = 180;
    const GONE_NANOS: u64 = 2_000_000_000;
    // Per received frame: its trigger (host monotonic ns), camera 2's status and markers,
    // camera 0's status.
    let seen = Arc::new(Mutex::new(Vec::<(u64, u8, u8, u8)>::new()));
    let c = seen.clone();
    let (port, receiver) = receive(move |d| {
        let status = |id: u8| d.frame.cameras.iter().find(|c| c.camera_id == id);
        let (s2, o2) = status(2).map_or((255, 0), |c| (c.status, c.observations));
        let s0 = status(0).map_or(255, |c| c.status);
        c.lock()
            .unwrap()
            .push((d.frame.stamps.trigger_nanos, s2, o2, s0));
    });
    let args = RunArgs {
        frames: Some(SETS),
        model: "off".into(),
        udp: format!("127.0.0.1:{port}"),
        http: "off".into(),
        discovery: "off".into(),
        set_deadline_ms: Some(200.0),
        // Camera 2 is unplugged after 30 frames and comes back 2 s later (wall clock, as a
        // real unplug: ~60 sets at 30 Hz, fewer where the machine renders the rig slower).
        sim_fault: vec!["cam2:unplug@30+2000".into()],
        status_interval_secs: 0.5,
        ..RunArgs::default()
    };
    let report = democap::run::run_with_report(&args).unwrap();
    receiver.join().unwrap();
    let mut seen = seen.lock().unwrap().clone();
    seen.sort_by_key(|f| f.0);
    let frames = seen.len() as u64;
    let is_lost = |f: &(u64, u8, u8, u8)| f.1 == 4;
    let is_ok = |f: &(u64, u8, u8, u8)| f.1 == 0 && f.2 > 0;
    let lost = seen.iter().filter(|f| is_lost(f)).count() as u64;
    let first_lost = seen.iter().position(is_lost);
    let back = first_lost.and_then(|i| seen[i..].iter().position(is_ok).map(|j| i + j));
    let ok_before = seen[..first_lost.unwrap_or(0)]
        .iter()
        .filter(|f| is_ok(f))
        .count();
    let ok_after = back.map_or(0, |b| seen[b..].iter().filter(|f| is_ok(f)).count());
    let ok0 = seen.iter().filter(|f| f.3 == 0).count() as u64;
    println!(
        "{:#?}\nreceived {frames}: camera 2 lost in {lost} (from frame {first_lost:?}, back at {back:?}), ok before {ok_before} and after {ok_after}, camera 0 ok in {ok0}",
        report.state_changes
    );
    assert_eq!(report.frame_sets, SETS);
    assert!(frames >= SETS * 9 / 10, "received {frames} of {SETS}");
    let (Some(first_lost), Some(back)) = (first_lost, back) else {
        panic!("camera 2 never marked lost, or never back: {lost} lost frames");
    };
    // Gone for 2 s: the sets triggered from its unplug to its return span those 2 s (less one
    // set period at most, plus the rejoin's pickup), however fast this machine renders the rig.
    let outage_nanos = seen[back].0 - seen[first_lost].0;
    assert!(
        (GONE_NANOS * 3 / 4..=GONE_NANOS * 7 / 4).contains(&outage_nanos),
        "camera 2 seen gone for {outage_nanos} ns, unplugged for {GONE_NANOS}"
    );
    // Marked lost (not late: it is not waited for) in the frames of those sets.
    let window = (back - first_lost) as u64;
    assert!(window >= 5, "only {window} sets while camera 2 was gone");
    assert!(
        lost >= window * 9 / 10,
        "lost in {lost} of the {window} sets while gone"
    );
    assert!(lost <= window + 1, "lost in {lost}, gone for {window} sets");
    // Delivering before and after, without a restart; the others throughout.
    assert!(ok_before >= 20, "camera 2 ok in {ok_before} frames before");
    assert!(
        ok_after >= 40,
        "camera 2 ok in {ok_after} frames after it rejoined"
    );
    assert!(ok0 >= frames * 9 / 10, "camera 0 ok in {ok0} of {frames}");
    // Said once each, with the reason.
    let said = |text: &str| {
        report
            .state_changes
            .iter()
            .filter(|l| l.contains(text))
            .count()
    };
    assert_eq!(
        said("camera 2 (south): lost: unplugged (simulated); the others go on"),
        1,
        "{:#?}",
        report.state_changes
    );
    assert_eq!(
        said("camera 2 (south): rejoined"),
        1,
        "{:#?}",
        report.state_changes
    );
    assert!(said("-> lost") >= 1, "{:#?}", report.state_changes);
}

#[test]
fn a_bad_fault_or_deadline_is_refused_by_name() {
    for (fault, deadline, says) in [
        ("cam9:stall@3", None, "camera 9 does not exist"),
        ("cam1:late=abc", None, "late= takes milliseconds"),
        ("camera1:stall@3", None, "cam0, cam1"),
        ("model:fail-every=0", None, "fail-every= takes a call count"),
        ("cam1:unplug@3", None, "unplug@ takes FRAMES+MS"),
        ("cam1:unplug@3+x", None, "unplug@K+MS takes milliseconds"),
        ("cam1:stall@3", Some(-1.0), "--set-deadline-ms"),
    ] {
        let args = RunArgs {
            frames: Some(3),
            model: "off".into(),
            udp: "off".into(),
            http: "off".into(),
            discovery: "off".into(),
            sim_fault: vec![fault.into()],
            set_deadline_ms: deadline,
            ..RunArgs::default()
        };
        let e = democap::run::run_with_report(&args).unwrap_err();
        assert!(e.to_string().contains(says), "{fault}: {e}");
        assert_eq!(e.exit_code(), 78, "{fault}");
    }
}

#[test]
fn the_selftest_passes_the_simulated_rig_and_fails_a_camera_that_drops_out() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    use democap::selftest::{SelftestArgs, selftest_report};
    // A 150 ms set deadline: the simulated cameras render on the CPU, and a loaded machine
    // must not make them miss their pulses.
    let ok = selftest_report(&SelftestArgs {
        sim: true,
        seconds: 2.0,
        set_deadline_ms: Some(150.0),
        ..SelftestArgs::default()
    })
    .unwrap();
    println!("{}", ok.lines().join("\n"));
    assert!(ok.passed(), "{:#?}", ok);
    assert_eq!(ok.cameras.len(), 4);
    for c in &ok.cameras {
        // One frame per pulse fired (the pulse rate itself depends on the machine's load:
        // the selftest fires each pulse after the last set's detection).
        assert!(c.frames as f64 >= 0.9 * ok.pulses as f64, "{c:?}");
        assert!(c.frames <= ok.pulses + 2, "{c:?}");
        assert!(c.fps > 0.0 && c.fps <= 33.0, "{c:?}");
        assert!(c.on_pulse as f64 >= 0.9 * ok.pulses as f64, "{c:?}");
        assert_eq!(c.sync, "synced", "{c:?}");
        // Of the 53 markers, one camera sees some, never more than all.
        assert!((5.0..=53.0).contains(&c.markers_per_frame), "{c:?}");
    }
    // Camera 1 unplugged for half a second, and camera 3 stalled: both fail, by name. (The
    // stalled camera holds each set to its deadline, so the others' verdicts depend on the
    // machine's load: not asserted.)
    let bad = selftest_report(&SelftestArgs {
        sim: true,
        seconds: 2.0,
        sim_fault: vec!["cam1:unplug@10+500".into(), "cam3:stall@15".into()],
        ..SelftestArgs::default()
    })
    .unwrap();
    let text = bad.lines().join("\n");
    println!("{text}");
    assert!(!bad.passed());
    assert!(
        bad.cameras[1]
            .problems
            .iter()
            .any(|p| p.contains("lost 1 time(s): unplugged (simulated)")),
        "{text}"
    );
    assert!(
        bad.cameras[3]
            .problems
            .iter()
            .any(|p| p.contains("under 90 % of its trigger")),
        "{text}"
    );
    assert!(text.ends_with("selftest: FAILED"), "{text}");
    // Every frame of camera 0 60 ms late, and a set deadline that waits for it: each pulse
    // waits for the last set, so the trigger itself falls behind its 30 Hz. That is a note on
    // the run, not a failure of the cameras, which each delivered a frame per pulse fired.
    let slow = selftest_report(&SelftestArgs {
        sim: true,
        seconds: 1.0,
        set_deadline_ms: Some(150.0),
        sim_fault: vec!["cam0:late=60".into()],
        ..SelftestArgs::default()
    })
    .unwrap();
    let text = slow.lines().join("\n");
    println!("{text}");
    assert!(slow.pulses as f64 / slow.seconds < 20.0, "{text}");
    assert!(
        slow.notes
            .iter()
            .any(|n| n.contains("Hz, under 90 % of 30 Hz")),
        "{text}"
    );
    assert!(slow.passed(), "{text}");
}
