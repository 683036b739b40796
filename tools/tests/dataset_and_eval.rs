//! The dataset tool on real shared data (a few clips) and the evaluation on what it wrote.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::path::{Path, PathBuf};

use democap_sim::RigConfig;
use democap_tools::baselines::{MeanPose, nearest_raw_point};
use democap_tools::dataset::{DatasetOptions, Split, bandai_labels, generate};
use democap_tools::eval::{DatasetTruth, Predictions, evaluate};
use democap_tools::npy;

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data")
}

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("democap-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn options(out: &Path, split: Split, clips: usize) -> DatasetOptions {
    DatasetOptions {
        data_dir: data(),
        out_dir: out.to_path_buf(),
        split,
        seed: 7,
        rig: RigConfig::default_rig().unwrap(),
        limit_clips: Some(clips),
        fps: democap_tools::dataset::DATASET_FPS,
        force: false,
        progress: false,
    }
}

#[test]
fn writes_a_split_python_can_read_and_refuses_to_overwrite() {
    let out = temp("ds");
    let s = generate(&options(&out, Split::Val, 3)).unwrap();
    assert_eq!(s.clips, 3);
    assert!(s.samples > 100, "{} samples", s.samples);
    assert!(s.cloud_points as f64 / s.samples as f64 > 30.0);
    let dir = out.join("val");
    assert!(!out.join("val.partial").exists());
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("index.json")).unwrap()).unwrap();
    assert_eq!(index["samples"].as_u64().unwrap() as usize, s.samples);
    assert_eq!(index["clips"].as_array().unwrap().len(), 3);
    assert!(index["clips"][0]["content"].is_string());
    // Every array has the shape the index promises.
    let (shape, m) = npy::decode_f32(&std::fs::read(dir.join("markers_mm.npy")).unwrap()).unwrap();
    assert_eq!(shape, vec![s.samples, 53, 3]);
    assert!(m.iter().all(|v| v.is_finite()));
    let (shape, q) =
        npy::decode_f32(&std::fs::read(dir.join("joint_orientations_xyzw.npy")).unwrap()).unwrap();
    assert_eq!(shape, vec![s.samples, 19, 4]);
    for c in q.chunks_exact(4) {
        let n = (c.iter().map(|v| v * v).sum::<f32>()).sqrt();
        assert!((n - 1.0).abs() < 1e-4);
    }
    let truth = DatasetTruth::load(&dir).unwrap();
    assert_eq!(truth.len(), s.samples);
    // Deterministic for a seed.
    let again = generate(&DatasetOptions {
        force: true,
        ..options(&out, Split::Val, 3)
    })
    .unwrap();
    assert_eq!(again.cloud_points, s.cloud_points);
    // Refuses to overwrite without --force, naming the folder.
    let e = generate(&options(&out, Split::Val, 3)).unwrap_err();
    assert!(e.contains("exists") && e.contains("val"), "{e}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn the_sfu_split_keeps_real_markers_and_their_gaps() {
    let out = temp("sfu");
    let s = generate(&options(&out, Split::Sfu, 1)).unwrap();
    // 1,377 frames at 120 Hz resampled to 30 Hz.
    assert_eq!(s.samples, 345);
    let truth = DatasetTruth::load(&out.join("sfu")).unwrap();
    let missing = truth
        .markers
        .iter()
        .flatten()
        .filter(|m| !m.is_finite())
        .count();
    assert!(
        missing > 0,
        "the real take has gaps; they must stay visible as NaN"
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_split_at_another_rate_samples_the_same_motion_more_often_and_says_its_rate() {
    let out30 = temp("rate30");
    let out90 = temp("rate90");
    let s30 = generate(&options(&out30, Split::Val, 1)).unwrap();
    let s90 = generate(&DatasetOptions {
        fps: 90.0,
        ..options(&out90, Split::Val, 1)
    })
    .unwrap();
    // The clip's duration at three times the rate (each ends on its last whole sample).
    assert!(
        (3 * (s30.samples - 1) + 1..3 * s30.samples + 1).contains(&s90.samples),
        "{} samples at 90 Hz, {} at 30",
        s90.samples,
        s30.samples
    );
    let (t30, t90) = (
        DatasetTruth::load(&out30.join("val")).unwrap(),
        DatasetTruth::load(&out90.join("val")).unwrap(),
    );
    assert_eq!((t30.fps, t90.fps), (30.0, 90.0));
    // Every third 90 Hz sample is the same instant of the same subject's motion as a 30 Hz
    // one; the ones between lie between them.
    for k in 0..s30.samples {
        let (a, b) = (t30.joints[k], t90.joints[3 * k]);
        let off = a
            .iter()
            .zip(&b)
            .map(|(p, q)| p.distance(*q))
            .fold(0.0, f32::max);
        assert!(off < 1e-2, "sample {k}: {off} mm");
    }
    let k = s30.samples / 2;
    let hips = democap_core::body::joint::HIPS;
    let (p, q, m) = (
        t30.joints[k][hips],
        t30.joints[k + 1][hips],
        t90.joints[3 * k + 1][hips],
    );
    assert!(
        m.distance(p + (q - p) / 3.0) < 0.2 * p.distance(q).max(1.0),
        "{p} {m} {q}"
    );
    // The SFU take at its own 120 Hz: all 1,377 frames; 90 Hz does not divide it.
    let sfu = temp("rate-sfu");
    let s = generate(&DatasetOptions {
        fps: 120.0,
        ..options(&sfu, Split::Sfu, 1)
    })
    .unwrap();
    assert_eq!(s.samples, 1377);
    assert_eq!(DatasetTruth::load(&sfu.join("sfu")).unwrap().fps, 120.0);
    let e = generate(&DatasetOptions {
        fps: 90.0,
        force: true,
        ..options(&sfu, Split::Sfu, 1)
    })
    .unwrap_err();
    assert!(e.contains("--fps 90") && e.contains("divide 120"), "{e}");
    for fps in [0.0, -30.0, f64::NAN, 5000.0] {
        let e = generate(&DatasetOptions {
            fps,
            ..options(&temp("rate-bad"), Split::Val, 1)
        })
        .unwrap_err();
        assert!(
            e.contains("--fps") && e.contains("at most 1000"),
            "{fps}: {e}"
        );
    }
    for d in [out30, out90, sfu] {
        let _ = std::fs::remove_dir_all(&d);
    }
}

#[test]
fn baselines_score_as_expected() {
    let out = temp("base");
    generate(&options(&out, Split::Train, 4)).unwrap();
    generate(&options(&out, Split::Test, 3)).unwrap();
    let train = DatasetTruth::load(&out.join("train")).unwrap();
    let test = DatasetTruth::load(&out.join("test")).unwrap();
    let mean = MeanPose::fit(&train).unwrap().predict(&test);
    let r = evaluate("mean pose", &test, &mean).unwrap();
    let j = r.joints.unwrap();
    // Knows nothing of the frame: far off, but not absurdly (it is a body at the cloud).
    assert!(j.mean_mm > 80.0 && j.mean_mm < 600.0, "{}", j.mean_mm);
    let oracle = nearest_raw_point(&test);
    let r = evaluate("oracle", &test, &oracle).unwrap();
    assert!(r.joints.is_none());
    let m = r.markers.unwrap();
    assert!(m.mean_mm < j.mean_mm, "the oracle must beat the mean pose");
    assert!(m.mean_mm > 5.0, "the capture leaves error: {}", m.mean_mm);
    // Saved predictions load back identically.
    let p = out.join("pred");
    oracle.save(&p).unwrap();
    let back = Predictions::load(&p).unwrap();
    assert_eq!(back.markers.unwrap().len(), test.len());
    let _ = std::fs::remove_dir_all(&out);
}

/// democap-eval's report read by a reader that stopped (`| head`): no panic, success, and
/// the file asked for is written in full. (It starts the binary as a process: skipped in
/// tools/cross-test.sh, like the app's process tests.)
#[test]
fn a_report_whose_reader_stopped_is_still_written_in_full() {
    let out = temp("pipe");
    generate(&options(&out, Split::Test, 1)).unwrap();
    let test = DatasetTruth::load(&out.join("test")).unwrap();
    let p = out.join("pred");
    nearest_raw_point(&test).save(&p).unwrap();
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let json = out.join("score.json");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_democap-eval"))
        .args(["score", "--dataset"])
        .arg(out.join("test"))
        .arg("--predictions")
        .arg(&p)
        .arg("--json")
        .arg(&json)
        .stdout(writer)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        run.status.success() && !stderr.contains("panic"),
        "{stderr}"
    );
    let scored: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(scored["samples"].as_u64(), Some(test.len() as u64));
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bad_input_names_the_problem() {
    let out = temp("bad");
    let mut o = options(&out, Split::Val, 1);
    o.data_dir = PathBuf::from("/nonexistent/data");
    let e = generate(&o).unwrap_err();
    assert!(e.contains("/nonexistent/data/bandai/val"), "{e}");
    assert!(!out.join("val").exists());
    assert!(Split::parse("trian").unwrap_err().contains("trian"));
    assert_eq!(
        bandai_labels("dataset-2_raise-up-both-hands_elderly_003.bvh.gz").unwrap(),
        ("raise-up-both-hands".into(), "elderly".into(), "003".into())
    );
    assert!(bandai_labels("walk.bvh.gz").is_err());
    assert!(DatasetTruth::load(Path::new("/nonexistent")).is_err());
    assert!(Predictions::load(&out).is_err());
}
