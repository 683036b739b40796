//! The refinement with the cameras' rays runs in `democap run`'s loop: with it (the default)
//! a solved frame set carries markers placed by two cameras' rays, named by those two
//! cameras in the frame's camera masks (and some on a near camera's own point, named by
//! it); with `--no-refine` none are (the model's output goes out as it is). Its accuracy is measured by `democap-eval refine` on the dataset splits
//! (model/README.md), not here.

#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::sync::{Arc, Mutex};

use democap::RunArgs;
use democap_core::wire::FLAG_NOT_SOLVED;
use democap_tests::{FP32_MODEL, receive};

/// The two loop runs take the same cores; one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

/// What the receiver saw of the solved frames.
#[derive(Clone, Copy, Debug, Default)]
struct Seen {
    solved: u64,
    /// Markers with exactly two cameras in their mask, and their confidences summed (0..255).
    two_camera_markers: u64,
    two_camera_confidence: f64,
    /// Every other marker, and their confidences summed.
    other_markers: u64,
    other_confidence: f64,
    /// Per frame the joints' mean confidence (0..1), summed.
    joint_confidence: f64,
}

/// (report, what the receiver saw)
fn run_seen(no_refine: bool, status_interval_secs: f64) -> (democap::run::RunReport, Seen) {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let counts = Arc::new(Mutex::new(Seen::default()));
    let c = counts.clone();
    let (port, receiver) = receive(move |d| {
        if d.flags & FLAG_NOT_SOLVED != 0 {
            return;
        }
        let mut n = c.lock().unwrap();
        n.solved += 1;
        for m in &d.frame.markers {
            if m.camera_mask.count_ones() == 2 {
                n.two_camera_markers += 1;
                n.two_camera_confidence += f64::from(m.confidence);
            } else {
                n.other_markers += 1;
                n.other_confidence += f64::from(m.confidence);
            }
        }
        let joints = d.frame.joints.len().max(1) as f64;
        n.joint_confidence += d
            .frame
            .joints
            .iter()
            .map(|j| f64::from(j.confidence) / 255.0)
            .sum::<f64>()
            / joints;
    });
    let args = RunArgs {
        frames: Some(90),
        // The fp32 file: the same on every host (int8 is slow on some), and what the
        // refinement gets makes no difference to it.
        model: FP32_MODEL.into(),
        no_refine,
        set_deadline_ms: Some(2000.0),
        udp: format!("127.0.0.1:{port}"),
        http: "off".into(),
        discovery: "off".into(),
        status_interval_secs,
        ..RunArgs::default()
    };
    let report = democap::run::run_with_report(&args).unwrap();
    receiver.join().unwrap();
    let n = *counts.lock().unwrap();
    (report, n)
}

/// (report, solved frames received, markers with exactly two cameras in their mask)
fn run(no_refine: bool) -> (democap::run::RunReport, u64, u64) {
    let (report, n) = run_seen(no_refine, 60.0);
    (report, n.solved, n.two_camera_markers)
}

#[test]
fn solved_frames_carry_markers_measured_by_two_cameras_unless_refinement_is_off() {
    let (refined, solved, two_camera_markers) = run(false);
    assert!(solved >= 10, "{solved} solved frames received");
    assert!(
        refined.measured_markers_per_set > 5.0,
        "{} markers per set placed on measured points",
        refined.measured_markers_per_set
    );
    // Those placed by two cameras' rays (not on a near camera's own point) each name their
    // two cameras on the wire (a marker the model placed near a merged two-camera cloud
    // point may too, so at least as many).
    let single = refined.single_camera_markers_per_set;
    assert!((0.0..=refined.measured_markers_per_set).contains(&single));
    let by_two = refined.measured_markers_per_set - single;
    assert!(
        by_two > 5.0,
        "{by_two} markers per set placed by two cameras' rays"
    );
    assert!(
        two_camera_markers as f64 >= 0.9 * by_two * solved as f64,
        "{two_camera_markers} two-camera markers in {solved} frames ({single:.1} per set on one camera's near point)"
    );

    // Body segments fitted to measured markers (three or more on one segment).
    assert!(
        refined.segments_per_set > 0.5,
        "{} segments per set",
        refined.segments_per_set
    );

    let refined_per_frame = two_camera_markers as f64 / solved as f64;

    let (plain, solved, two_camera_markers) = run(true);
    assert!(solved >= 10, "{solved} solved frames received");
    assert_eq!(plain.measured_markers_per_set, 0.0);
    assert_eq!(plain.segments_per_set, 0.0);
    // Nor a judgement of each joint: the network's own heatmap peaks go out as the
    // confidences, and the run reports no mean joint confidence.
    assert!(plain.mean_joint_confidence.is_nan());
    // Without the refinement a two-camera mask comes only from the rare merged cloud point
    // (0.35 % of the points in the datasets).
    let plain_per_frame = two_camera_markers as f64 / solved as f64;
    assert!(
        plain_per_frame < 0.25 * refined_per_frame,
        "two-camera markers per frame: {plain_per_frame:.2} unrefined, {refined_per_frame:.2} refined"
    );
}

#[test]
fn each_marker_and_joint_is_sent_with_its_chance_of_being_within_50_mm() {
    let (report, seen) = run_seen(false, 0.5);
    assert!(seen.solved >= 10, "{seen:?}");
    // The status intervals judged how well the cameras cover the walking performer, and
    // said it once (a change of coverage is said when it happens).
    let coverage: Vec<&String> = report
        .state_changes
        .iter()
        .filter(|l| l.starts_with("the performer is "))
        .collect();
    assert!(
        !coverage.is_empty() && coverage[0].contains("covered (mean joint confidence "),
        "{:#?}",
        report.state_changes
    );
    assert!(
        coverage
            .windows(2)
            .all(|w| w[0].split(" (").next() != w[1].split(" (").next()),
        "{coverage:#?}"
    );
    // The joints' mean confidence on the wire is the run's (to the wire's 1/255 steps).
    let on_wire = seen.joint_confidence / seen.solved as f64;
    let said = report.mean_joint_confidence;
    assert!(said > 0.0 && said <= 1.0, "{said}");
    assert!(
        (on_wire - said).abs() < 0.01,
        "{on_wire:.4} on the wire, {said:.4} in the report"
    );
    // Markers two cameras' rays placed are sent as far surer than the rest (the tables say
    // 97 % and more of those end within 50 mm).
    let two = seen.two_camera_confidence / seen.two_camera_markers.max(1) as f64;
    let other = seen.other_confidence / seen.other_markers.max(1) as f64;
    assert!(
        seen.two_camera_markers > 0 && seen.other_markers > 0,
        "{seen:?}"
    );
    assert!(two > 230.0, "{two:.1} / 255 for the two-camera markers");
    assert!(two > other + 20.0, "{two:.1} against {other:.1} / 255");
}

#[test]
fn a_camera_unplugged_for_a_while_is_refined_as_lost_and_not_before() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let solve = |sim_fault: Vec<String>| {
        let (port, receiver) = receive(|_| {});
        let args = RunArgs {
            frames: Some(150),
            model: FP32_MODEL.into(),
            // Short, so that the sets without camera 2 are not held back waiting for it.
            set_deadline_ms: Some(200.0),
            udp: format!("127.0.0.1:{port}"),
            http: "off".into(),
            discovery: "off".into(),
            sim_fault,
            status_interval_secs: 60.0,
            ..RunArgs::default()
        };
        let report = democap::run::run_with_report(&args).unwrap();
        receiver.join().unwrap();
        report
    };
    // All four cameras: never lost.
    let whole = solve(Vec::new());
    assert!(whole.solved >= 10, "{whole:?}");
    assert_eq!(whole.sets_with_a_camera_lost, 0, "{whole:?}");
    // Camera 2 unplugged after 30 frames for 3 s: its sets come without it, and after
    // `camera_lost_sets` (10) of them the refinement takes it as lost, until it is back.
    let unplugged = solve(vec!["cam2:unplug@30+3000".into()]);
    println!(
        "{} of {} solved sets refined with a camera lost ({} of {} without the unplug)",
        unplugged.sets_with_a_camera_lost,
        unplugged.solved,
        whole.sets_with_a_camera_lost,
        whole.solved
    );
    assert!(unplugged.solved >= 10, "{unplugged:?}");
    assert!(
        unplugged.sets_with_a_camera_lost > 0
            && unplugged.sets_with_a_camera_lost < unplugged.solved,
        "{} of {} solved sets refined with a camera lost",
        unplugged.sets_with_a_camera_lost,
        unplugged.solved
    );
}

#[test]
fn the_config_file_turns_it_off_or_sets_it_and_a_flag_given_wins() {
    let dir = std::env::temp_dir().join(format!("democap-refine-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("democap.toml");
    let with = |text: &str, no_refine: bool| {
        std::fs::write(&cfg, text).unwrap();
        democap::config::settings(&RunArgs {
            config: Some(cfg.clone()),
            no_refine,
            ..RunArgs::default()
        })
    };
    assert!(
        with("[model]\nrefine = false\n", false)
            .unwrap()
            .args
            .no_refine
    );
    assert!(
        !with("[model]\nrefine = true\n", false)
            .unwrap()
            .args
            .no_refine
    );
    assert!(!with("", false).unwrap().args.no_refine, "on by default");
    // `--no-refine` on the command line wins over the file.
    assert!(
        with("[model]\nrefine = true\n", true)
            .unwrap()
            .args
            .no_refine
    );
    // A value that is not a boolean is refused, naming the key.
    let e = with("[model]\nrefine = \"sometimes\"\n", false).unwrap_err();
    assert!(e.to_string().contains("refine"), "{e}");
    // The `[refine]` section sets the stage's parameters; unknown keys and values that
    // cannot work are refused by name.
    let s = with("[refine]\nlabel_gate_mm = 150.0\n", false).unwrap();
    assert_eq!(s.refine.label_gate_mm, 150.0);
    assert_eq!(
        s.refine.ray_gate_mm,
        democap_core::refine::RefineConfig::default().ray_gate_mm
    );
    let e = with("[refine]\nlabel_gate = 150.0\n", false).unwrap_err();
    assert!(e.to_string().contains("label_gate"), "{e}");
    let e = with("[refine]\nfield_scale_mm = -1.0\n", false).unwrap_err();
    assert!(e.to_string().contains("field_scale_mm"), "{e}");
    // `[model] subject` names a saved subject calibration; `--subject` wins over it.
    std::fs::write(&cfg, "[model]\nsubject = \"/var/lib/democap/alice.json\"\n").unwrap();
    let from_file = democap::config::settings(&RunArgs {
        config: Some(cfg.clone()),
        ..RunArgs::default()
    })
    .unwrap();
    assert_eq!(
        from_file.args.subject.as_deref(),
        Some(std::path::Path::new("/var/lib/democap/alice.json"))
    );
    let flag = democap::config::settings(&RunArgs {
        config: Some(cfg.clone()),
        subject: Some("bob.json".into()),
        ..RunArgs::default()
    })
    .unwrap();
    assert_eq!(
        flag.args.subject.as_deref(),
        Some(std::path::Path::new("bob.json"))
    );
    let _ = std::fs::remove_dir_all(&dir);
}
