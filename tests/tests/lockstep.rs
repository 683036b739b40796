//! `democap run --lockstep` and `--motion`: the whole loop made measurable. A lockstep run
//! solves every frame set, in order, none dropped or incomplete, and gives the same frames
//! for a seed twice; `--motion` plays a recorded clip worn and placed as democap-dataset
//! places that clip in its split. `tools/loop-eval.sh` uses both to score the whole loop on
//! a split (docs/accuracy.md, "The whole loop"); here one val clip is held to a bound, with
//! the refinement and without.

#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use democap::{AppError, RunArgs};
use democap_core::body::{JOINT_COUNT, joint};
use democap_sim::bvh::JointTrack;
use democap_sim::clip::ClipMotion;
use democap_tests::{FP32_MODEL, receive};
use democap_tools::dataset::{DatasetOptions, Split, generate};
use democap_tools::eval::DatasetTruth;
use glam::Vec3;

/// The loop runs take the same cores; one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data")
}

/// A Bandai split's clips, sorted as democap-dataset sorts them.
fn clips_of(split: &str) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(data().join("bandai").join(split))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".bvh.gz"))
        .collect();
    files.sort();
    files
}

/// Each received frame's joints by sequence, and the run's report.
fn run_received(args: RunArgs) -> (democap::run::RunReport, BTreeMap<u32, [Vec3; JOINT_COUNT]>) {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let frames = Arc::new(Mutex::new(BTreeMap::new()));
    let f = frames.clone();
    let (port, receiver) = receive(move |d| {
        if d.frame.joints.len() != JOINT_COUNT {
            return;
        }
        let mut j = [Vec3::NAN; JOINT_COUNT];
        for s in &d.frame.joints {
            j[s.joint as usize] = Vec3::from_array(s.position_mm);
        }
        f.lock().unwrap().insert(d.frame.sequence, j);
    });
    let report = democap::run::run_with_report(&RunArgs {
        udp: format!("127.0.0.1:{port}"),
        http: "off".into(),
        discovery: "off".into(),
        status_interval_secs: 60.0,
        ..args
    })
    .unwrap();
    receiver.join().unwrap();
    let frames = std::mem::take(&mut *frames.lock().unwrap());
    (report, frames)
}

#[test]
fn a_lockstep_run_solves_every_set_in_order_and_sends_the_same_frames_twice_and_on_two_view_threads()
 {
    const SETS: u64 = 40;
    let args = || RunArgs {
        frames: Some(SETS),
        // The fp32 file: the same on every host (int8 is slow on some).
        model: FP32_MODEL.into(),
        lockstep: true,
        ..RunArgs::default()
    };
    let (first, first_frames) = run_received(args());
    let (second, second_frames) = run_received(args());
    for r in [&first, &second] {
        assert_eq!(r.solved, SETS, "{r:?}");
        assert_eq!(r.not_solved, 0);
        assert_eq!(r.dropped_oldest, 0);
        assert_eq!(r.incomplete_sets, 0);
        assert_eq!(r.truth_sets, SETS);
        assert!(
            r.camera_missing.iter().all(|m| *m == 0),
            "{:?}",
            r.camera_missing
        );
        // The model and the refinement at work (the walk is well inside the volume).
        assert!(
            r.joint_error_mm > 1.0 && r.joint_error_mm < 80.0,
            "{} mm",
            r.joint_error_mm
        );
        assert!((0.0..=1.0).contains(&r.joint_pck50));
    }
    // The same seed: the same errors, to the bit, and the same joints in every frame both
    // runs' receivers got (a datagram lost on localhost is only left out of the comparison).
    assert_eq!(first.joint_error_mm, second.joint_error_mm);
    assert_eq!(first.marker_error_mm, second.marker_error_mm);
    assert_eq!(first.joint_pck50, second.joint_pck50);
    let both: Vec<u32> = first_frames
        .keys()
        .filter(|k| second_frames.contains_key(k))
        .copied()
        .collect();
    assert!(
        both.len() as u64 >= SETS - 4,
        "{} frames in both",
        both.len()
    );
    for k in both {
        assert_eq!(first_frames[&k], second_frames[&k], "frame {k}");
    }
    // Every set went out once: the sequence numbers received are within 0..SETS.
    assert!(first_frames.keys().all(|k| u64::from(*k) < SETS));

    // The model's two views on two threads (`--view-threads 2`, fused in the firmware as
    // the graph fuses them) send the same frames as the whole graph on one.
    let (two, two_frames) = run_received(RunArgs {
        view_threads: 2,
        ..args()
    });
    assert_eq!(two.solved, SETS);
    assert_eq!(two.joint_error_mm, first.joint_error_mm);
    let mut compared = 0;
    for (k, joints) in &two_frames {
        if let Some(one) = first_frames.get(k) {
            assert_eq!(joints, one, "frame {k} on two view threads");
            compared += 1;
        }
    }
    assert!(compared as u64 >= SETS - 8, "{compared} frames compared");
}

#[test]
fn a_clip_is_played_as_the_dataset_places_it_and_loops() {
    // A walk: it ends far from where it starts, so the loop's jump back is seen.
    let clips = clips_of("test");
    let index = clips
        .iter()
        .position(|p| p.to_string_lossy().contains("_walk_"))
        .unwrap();
    let clip = &clips[index];
    let track = JointTrack::read(clip).unwrap();
    let frames = track.len();
    // Past the clip's end, so that the loop is met.
    let sets = frames as u64 + 10;
    let (report, received) = run_received(RunArgs {
        frames: Some(sets),
        model: "off".into(),
        no_noise: true,
        lockstep: true,
        motion: Some(clip.clone()),
        motion_index: index as u64,
        ..RunArgs::default()
    });
    assert_eq!(report.frame_sets, sets);
    assert!(
        received.len() as u64 >= sets - 4,
        "{} frames",
        received.len()
    );

    // The stream is the simulator's truth (--model off): the clip's joints at each frame's
    // mid-exposure (pulse k at k / 30 s, the exposure 1.5 ms), worn and placed as that clip
    // of a split made with seed 1 (the rig's seed).
    let placed = ClipMotion::as_in_split(track.clone(), 1, index as u64).looped();
    let mid_exposure_secs = 0.75e-3;
    let mut worst = 0.0f32;
    for (k, joints) in &received {
        let mut expected = [Vec3::ZERO; JOINT_COUNT];
        placed.joints_at(f64::from(*k) / 30.0 + mid_exposure_secs, &mut expected);
        for (a, b) in joints.iter().zip(&expected) {
            worst = worst.max(a.distance(*b));
        }
    }
    assert!(worst < 0.05, "{worst} mm off the placed clip");

    // The same clip in democap-dataset's test split: the same subject and place (the
    // dataset samples at the pulses themselves, 0.75 ms before mid-exposure).
    let out = std::env::temp_dir().join(format!("democap-lockstep-{}", std::process::id()));
    generate(&DatasetOptions {
        data_dir: data(),
        out_dir: out.clone(),
        split: Split::Test,
        seed: 1,
        rig: democap_sim::RigConfig::default_rig().unwrap(),
        limit_clips: Some(index + 1),
        fps: 30.0,
        force: true,
        progress: false,
    })
    .unwrap();
    let truth = DatasetTruth::load(&out.join("test")).unwrap();
    let of_clip: Vec<&[Vec3; JOINT_COUNT]> = truth
        .joints
        .iter()
        .zip(&truth.clip)
        .filter(|(_, c)| **c == index as i32)
        .map(|(j, _)| j)
        .collect();
    // The dataset samples the clip's span (frames - 1 frame times) at 30 Hz: its frames,
    // or one fewer where the span's float product falls short of the last.
    assert!(
        (frames - 1..=frames).contains(&of_clip.len()),
        "{}",
        of_clip.len()
    );
    let mut worst_vs_dataset = 0.0f32;
    for (f, j) in of_clip.iter().enumerate() {
        let Some(joints) = received.get(&(f as u32)) else {
            continue;
        };
        worst_vs_dataset = worst_vs_dataset.max(joints[joint::HIPS].distance(j[joint::HIPS]));
    }
    let _ = std::fs::remove_dir_all(&out);
    assert!(
        worst_vs_dataset < 5.0,
        "{worst_vs_dataset} mm off the dataset's hips"
    );

    // After the last frame the clip starts again: set `frames` is the first set's pose
    // again (one clip period later), not the last frame held.
    let (Some(start), Some(looped), Some(last)) = (
        received.get(&0),
        received.get(&(frames as u32)),
        received.get(&(frames as u32 - 1)),
    ) else {
        panic!("sets 0, {} and {frames} not all received", frames - 1);
    };
    for j in 0..JOINT_COUNT {
        assert!(start[j].distance(looped[j]) < 0.05, "joint {j}");
    }
    assert!(
        last[joint::HIPS].distance(looped[joint::HIPS]) > 1.0,
        "the clip's last frame held: {:?}",
        last[joint::HIPS]
    );
}

#[test]
fn lockstep_and_motion_refuse_what_they_cannot_do_and_say_why() {
    let fails = |args: RunArgs| {
        democap::run::run_with_report(&RunArgs {
            frames: Some(5),
            model: "off".into(),
            udp: "off".into(),
            http: "off".into(),
            discovery: "off".into(),
            ..args
        })
        .unwrap_err()
    };
    let config = |e: AppError| match e {
        AppError::Config(m) => m,
        other => panic!("not a configuration error: {other:?}"),
    };
    // An unplugged camera comes back after a wall-clock time, which a lockstep run does not
    // keep; a set deadline does not apply to it.
    let m = config(fails(RunArgs {
        lockstep: true,
        sim_fault: vec!["cam1:unplug@10+500".into()],
        ..RunArgs::default()
    }));
    assert!(
        m.contains("--lockstep") && m.contains("cam1:unplug@10+500") && m.contains("stall@K"),
        "{m}"
    );
    let m = config(fails(RunArgs {
        lockstep: true,
        set_deadline_ms: Some(30.0),
        ..RunArgs::default()
    }));
    assert!(m.contains("--set-deadline-ms 30"), "{m}");
    // A clip that is not there, and a file that is not a BVH clip.
    let missing = PathBuf::from("/nonexistent/take.bvh.gz");
    let e = fails(RunArgs {
        motion: Some(missing),
        ..RunArgs::default()
    });
    assert_eq!(e.exit_code(), 66, "{e}");
    assert!(e.to_string().contains("/nonexistent/take.bvh.gz"), "{e}");
    let not_bvh = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    let e = fails(RunArgs {
        motion: Some(not_bvh),
        ..RunArgs::default()
    });
    assert_eq!(e.exit_code(), 65, "{e}");
    assert!(e.to_string().contains("Cargo.toml"), "{e}");
}

#[test]
fn the_config_file_names_the_motion_and_the_flags_win_over_it() {
    let dir = std::env::temp_dir().join(format!("democap-motion-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("democap.toml");
    std::fs::write(&cfg, "[rig]\nmotion = \"take.bvh.gz\"\nmotion_index = 7\n").unwrap();
    let settings = |args: RunArgs| {
        democap::config::settings(&RunArgs {
            config: Some(cfg.clone()),
            ..args
        })
        .unwrap()
        .args
    };
    let from_file = settings(RunArgs::default());
    assert_eq!(from_file.motion.as_deref(), Some(Path::new("take.bvh.gz")));
    assert_eq!(from_file.motion_index, 7);
    let flags = settings(RunArgs {
        motion: Some("other.bvh".into()),
        motion_index: 2,
        ..RunArgs::default()
    });
    assert_eq!(flags.motion.as_deref(), Some(Path::new("other.bvh")));
    assert_eq!(flags.motion_index, 2);
    std::fs::write(&cfg, "[rig]\nmotion_index = -1\n").unwrap();
    let e = democap::config::settings(&RunArgs {
        config: Some(cfg.clone()),
        ..RunArgs::default()
    })
    .unwrap_err();
    assert!(e.to_string().contains("motion_index"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_lockstep_run_leaves_a_stalled_camera_out_from_its_set_on_and_waits_for_the_others() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let report = democap::run::run_with_report(&RunArgs {
        frames: Some(20),
        model: "off".into(),
        lockstep: true,
        // Camera 2 delivers 5 frames, then none; camera 0 is slow, and waited for.
        sim_fault: vec!["cam2:stall@5".into(), "cam0:late=40".into()],
        udp: "off".into(),
        http: "off".into(),
        discovery: "off".into(),
        status_interval_secs: 60.0,
        ..RunArgs::default()
    })
    .unwrap();
    assert_eq!(report.frame_sets, 20);
    assert_eq!(report.camera_missing, [0, 0, 15, 0]);
    assert_eq!(report.incomplete_sets, 15);
    assert_eq!(report.camera_late, [0, 0, 0, 0]);
}

#[test]
fn through_the_whole_loop_the_refinement_brings_a_val_clip_to_within_25_mm() {
    // A val clip (a bye-bye wave, 83 frame sets), rendered, detected, solved by the fp32
    // model and refined, as `tools/loop-eval.sh` plays it (session 54: 15.6 mm refined,
    // 82.9 mm the model alone): the refinement's wiring in the box, judged by its result.
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let clips = clips_of("val");
    let index = clips
        .iter()
        .position(|p| p.ends_with("dataset-1_byebye_feminine_001.bvh.gz"))
        .unwrap();
    let run = |no_refine: bool| {
        democap::run::run_with_report(&RunArgs {
            frames: Some(83),
            model: FP32_MODEL.into(),
            no_refine,
            lockstep: true,
            motion: Some(clips[index].clone()),
            motion_index: index as u64,
            udp: "off".into(),
            http: "off".into(),
            discovery: "off".into(),
            status_interval_secs: 60.0,
            ..RunArgs::default()
        })
        .unwrap()
    };
    let refined = run(false);
    let alone = run(true);
    for r in [&refined, &alone] {
        assert_eq!(r.truth_sets, 83);
    }
    assert!(
        refined.joint_error_mm < 25.0 && refined.joint_pck50 > 0.85,
        "refined: {} mm, {} within 50 mm",
        refined.joint_error_mm,
        refined.joint_pck50
    );
    assert!(
        refined.joint_error_mm < 0.5 * alone.joint_error_mm,
        "refined {} mm against the model alone {} mm",
        refined.joint_error_mm,
        alone.joint_error_mm
    );
}
