//! `democap-eval refine` on a split made by the real dataset generator (shared data, the
//! simulated default rig): predictions a few centimetres off come back closer to the truth;
//! with one camera left nothing can be triangulated; the inputs it cannot use are refused
//! by name.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::path::{Path, PathBuf};

use democap_core::body::{JOINT_COUNT, MARKER_COUNT};
use democap_core::refine::RefineConfig;
use democap_core::refine::{MARKER_EVIDENCE_CELLS, Placement};
use democap_sim::RigConfig;
use democap_tools::dataset::{DatasetOptions, Split, generate};
use democap_tools::eval::{DatasetTruth, Predictions, evaluate};
use democap_tools::refine::{
    CONFIDENCE_PRIOR_COUNTS, CONFIDENCE_RADIUS_MM, ConfidenceTables, DROPPED_CAMERAS, SubjectStart,
    camera_centres, confidence_source, confidence_tables, dropped_cameras, one_model_sha256,
    predictions_model_sha256, refine_predictions, refine_predictions_from, refine_tables,
    tables_source,
};
use glam::Vec3;

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("democap-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn split(out: &Path) -> DatasetTruth {
    split_at(out, 2, democap_tools::dataset::DATASET_FPS)
}

/// The first `clips` clips of val, sampled at `fps`.
fn split_at(out: &Path, clips: usize, fps: f64) -> DatasetTruth {
    generate(&DatasetOptions {
        data_dir: Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data"),
        out_dir: out.to_path_buf(),
        split: Split::Val,
        seed: 11,
        rig: RigConfig::default_rig().unwrap(),
        limit_clips: Some(clips),
        fps,
        force: false,
        progress: false,
    })
    .unwrap();
    DatasetTruth::load(&out.join("val")).unwrap()
}

/// The truth moved as a model's error moves it: the whole body off by 40 mm in a direction
/// that turns from sample to sample, plus a different 15 mm per keypoint.
fn off_by_centimetres(truth: &DatasetTruth) -> Predictions {
    let wobble = |i: usize, k: usize| {
        let a = (i * 7 + k * 13) as f32;
        Vec3::new(a.sin(), (1.3 * a).cos(), (0.7 * a).sin()) * 15.0
    };
    let shift = |i: usize| {
        let a = i as f32 * 0.05;
        Vec3::new(a.cos(), 0.3, a.sin()).normalize() * 40.0
    };
    Predictions {
        markers: Some(
            truth
                .markers
                .iter()
                .enumerate()
                .map(|(i, m)| std::array::from_fn(|k| m[k] + shift(i) + wobble(i, k)))
                .collect(),
        ),
        joints: Some(
            truth
                .joints
                .iter()
                .enumerate()
                .map(|(i, j)| std::array::from_fn(|k| j[k] + shift(i) + wobble(i, k + 60)))
                .collect(),
        ),
        ..Predictions::default()
    }
}

#[test]
fn predictions_a_few_centimetres_off_come_back_towards_the_truth() {
    let out = temp("refine");
    let truth = split(&out);
    assert!(truth.len() > 100);
    let centres = camera_centres(&RigConfig::default_rig().unwrap()).unwrap();
    let pred = off_by_centimetres(&truth);
    let (refined, totals) =
        refine_predictions(&truth, &pred, None, &centres, RefineConfig::default()).unwrap();
    let before = evaluate("off", &truth, &pred).unwrap();
    let after = evaluate("refined", &truth, &refined).unwrap();
    let (mb, ma) = (
        before.markers.as_ref().unwrap().mean_mm,
        after.markers.as_ref().unwrap().mean_mm,
    );
    let (jb, ja) = (
        before.joints.as_ref().unwrap().mean_mm,
        after.joints.as_ref().unwrap().mean_mm,
    );
    let per_sample = totals.labelled as f64 / totals.samples as f64;
    assert!(
        per_sample > 10.0,
        "{per_sample} labelled markers per sample"
    );
    // The segment fits: without them the joints come back less far.
    let no_segments = RefineConfig {
        segment_min_markers: 0,
        segment_match_min: 0,
        ..RefineConfig::default()
    };
    let (plain, _) = refine_predictions(&truth, &pred, None, &centres, no_segments).unwrap();
    let jp = evaluate("plain", &truth, &plain)
        .unwrap()
        .joints
        .unwrap()
        .mean_mm;
    eprintln!(
        "markers {mb:.1} -> {ma:.1} mm, joints {jb:.1} -> {ja:.1} mm ({jp:.1} without segments)"
    );
    assert!(
        ja < 0.8 * jp,
        "joints {ja:.1} mm, {jp:.1} without segment fits"
    );
    assert!(ma < 0.7 * mb, "markers {mb:.1} -> {ma:.1} mm");
    assert!(ja < 0.85 * jb, "joints {jb:.1} -> {ja:.1} mm");
    // The labelled markers sit where two cameras' rays meet: within a few mm of the truth
    // (the simulated centroid error), far closer than the prediction was.
    let m = refined.markers.as_ref().unwrap();
    let close = m
        .iter()
        .zip(&truth.markers)
        .flat_map(|(r, t)| r.iter().zip(t.iter()).map(|(a, b)| a.distance(*b)))
        .filter(|d| *d < 3.0)
        .count();
    let share = close as f64 / (truth.len() * MARKER_COUNT) as f64;
    assert!(share > 0.2, "{share:.3} of markers within 3 mm");

    // Each clip's subject calibration taught by a first pass over the clip (a saved
    // calibration loaded): the unmeasured markers go where this subject has them. Fresh is
    // what `refine_predictions` does.
    let from = |start| {
        refine_predictions_from(
            &truth,
            &pred,
            None,
            &centres,
            RefineConfig::default(),
            start,
        )
        .unwrap()
    };
    let (fresh, _) = from(SubjectStart::Fresh);
    assert_eq!(
        (&fresh.markers, &fresh.joints),
        (&refined.markers, &refined.joints)
    );
    let (taught, taught_totals) = from(SubjectStart::TaughtByTheClip);
    assert!(taught_totals.subject_taught > 0);
    let mt = evaluate("taught", &truth, &taught)
        .unwrap()
        .markers
        .unwrap()
        .mean_mm;
    eprintln!("markers {ma:.2} mm fresh, {mt:.2} mm with the subject taught by the clip");
    assert!(
        mt < ma,
        "markers {ma:.2} mm fresh, {mt:.2} taught by the clip"
    );

    // With every camera but one removed there is nothing to triangulate, and without the
    // near single-camera points (with cameras lost, too) nothing moves but the model's
    // places smoothed over the samples that follow one another (step 0), and without that
    // nothing at all.
    let only_camera_0 = vec![0b1110u8; truth.len()];
    let unmeasured = RefineConfig {
        single_camera_sigma_max_mm: 0.0,
        single_camera_sigma_max_lost_mm: 0.0,
        ..RefineConfig::default()
    };
    let (smoothed, _) =
        refine_predictions(&truth, &pred, Some(&only_camera_0), &centres, unmeasured).unwrap();
    let first = |m: &Option<Vec<[Vec3; MARKER_COUNT]>>| m.as_ref().map(|m| m[0]);
    assert_eq!(
        first(&smoothed.markers),
        first(&pred.markers),
        "a clip's first sample"
    );
    assert_ne!(smoothed.markers, pred.markers);
    let (same, totals) = refine_predictions(
        &truth,
        &pred,
        Some(&only_camera_0),
        &centres,
        RefineConfig {
            model_filter_alpha: 1.0,
            ..unmeasured
        },
    )
    .unwrap();
    assert_eq!((totals.triangulated, totals.single_camera), (0, 0));
    // Cameras 1-3 silent from the first sample on: lost from the tenth of each run of
    // following samples (`camera_lost_sets`).
    assert!(totals.camera_lost > 0, "{totals:?}");
    // All three of them: every lost set has two or more cameras lost.
    assert_eq!(totals.cameras_lost_two, totals.camera_lost, "{totals:?}");
    assert_eq!(same.markers, pred.markers);
    assert_eq!(same.joints, pred.joints);
    // At the usual cap: with three cameras lost the wider one (`camera_lost_sets`) takes
    // points up to 100 mm off along their rays, more than this stand-in model is off (it
    // was chosen for one lost camera of four, on val: model/README.md, "A lost camera";
    // the core's unit test covers the switch).
    let (near, totals) = refine_predictions(
        &truth,
        &pred,
        Some(&only_camera_0),
        &centres,
        RefineConfig {
            camera_lost_sets: 0,
            ..RefineConfig::default()
        },
    )
    .unwrap();
    let alone = evaluate("camera 0 alone", &truth, &near).unwrap();
    eprintln!(
        "camera 0 alone: {totals:?}, markers {:.1} mm",
        alone.markers.as_ref().unwrap().mean_mm
    );
    // Camera 0's points near it are measured markers alone: the markers within 1.3 m of it
    // (a depth error of at most 33 mm, along its ray only) come closer than the model put
    // them. (Over all markers it is a wash here: at the gate, 1.64 m, a near point is 50 mm
    // off along its ray, as far as this stand-in model; on val the model is 100 mm and more
    // off where the subject nears one camera, model/README.md.)
    assert_eq!(totals.triangulated, 0);
    assert!(
        totals.single_camera > 0 && totals.labelled > 0,
        "{totals:?}"
    );
    let camera_0 = centres[0].unwrap();
    let near_error = |p: &Predictions| {
        let (mut sum, mut n) = (0.0f64, 0usize);
        for (t, q) in truth.markers.iter().zip(p.markers.as_ref().unwrap()) {
            for (a, b) in t.iter().zip(q) {
                if a.is_finite() && a.distance(camera_0) < 1300.0 {
                    sum += f64::from(a.distance(*b));
                    n += 1;
                }
            }
        }
        assert!(n > 20, "{n} markers within 1.3 m of camera 0");
        sum / n as f64
    };
    let (near_before, near_after) = (near_error(&pred), near_error(&near));
    eprintln!("within 1.3 m of camera 0: {near_before:.1} -> {near_after:.1} mm");
    assert!(
        near_after < 0.8 * near_before,
        "{near_before:.1} -> {near_after:.1} mm"
    );
    assert!(alone.markers.as_ref().unwrap().mean_mm < 1.05 * mb);

    // The tables the refinement is built with, counted on this split: shares between 0 and
    // 1, a front marker seen from in front far more often than from behind, body distances
    // symmetric with zeros on the diagonal, a knee marker near the knee joint.
    let tables = refine_tables(&out.join("val"), &centres).unwrap();
    assert_eq!(tables.samples, truth.len());
    assert!(
        tables
            .visibility
            .iter()
            .flatten()
            .all(|p| *p > 0.0 && *p < 1.0)
    );
    let strn = democap_core::body::marker_index("STRN").unwrap();
    let c7 = democap_core::body::marker_index("C7").unwrap();
    let lkne = democap_core::body::marker_index("LKNE").unwrap();
    assert!(tables.visibility[strn][6] > 5.0 * tables.visibility[strn][0]);
    assert!(tables.visibility[c7][0] > 5.0 * tables.visibility[c7][6]);
    for a in 0..MARKER_COUNT {
        assert_eq!(tables.marker_marker_mm[a][a], 0.0);
        for b in 0..MARKER_COUNT {
            assert!((tables.marker_marker_mm[a][b] - tables.marker_marker_mm[b][a]).abs() < 1e-6);
        }
    }
    let knee = tables.joint_marker_mm[democap_core::body::joint::LEFT_LEG][lkne];
    assert!(knee > 20.0 && knee < 150.0, "{knee} mm");
    // The segment templates: the left wrist stays within 10 mm RMS of its place in the
    // left forearm's template, and fitting that template to a sample's forearm markers puts
    // the wrist there.
    use democap_core::body::joint::{LEFT_FORE_ARM, LEFT_HAND};
    let wrist = tables
        .segment_joints
        .iter()
        .find(|(g, j, _, _)| *g as usize == LEFT_FORE_ARM && *j as usize == LEFT_HAND)
        .unwrap();
    assert!(wrist.3 < 10.0, "wrist spread {:.1} mm", wrist.3);
    let members: Vec<usize> = (0..MARKER_COUNT)
        .filter(|&i| tables.marker_segment[i] as usize == LEFT_FORE_ARM)
        .collect();
    assert!(members.len() >= 6, "{members:?}");
    let template = |p: [f64; 3]| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32);
    let mut worst = 0.0f32;
    for s in (0..truth.len()).step_by(25) {
        let fit = democap_core::refine::fit_similarity(
            members
                .iter()
                .map(|&i| (template(tables.marker_template_mm[i]), truth.markers[s][i])),
            true,
        )
        .unwrap();
        worst = worst.max(
            fit.apply(template(wrist.2))
                .distance(truth.joints[s][LEFT_HAND]),
        );
    }
    assert!(worst < 25.0, "wrist placed {worst:.1} mm off at worst");
    let source = tables_source(&tables, "test");
    assert!(
        source.contains("pub const VISIBILITY")
            && source.contains("pub const JOINT_MARKER_MM")
            && source.contains("pub const SEGMENT_JOINTS")
    );

    // The confidence tables counted on this split's refined predictions: every joint and
    // every marker with a truth once per sample, its hits the refined ones within 50 mm.
    let conf =
        confidence_tables(&truth, &[(&pred, None)], &centres, RefineConfig::default()).unwrap();
    assert_eq!(conf.samples, truth.len());
    let sum = |c: &[(u64, u64)]| c.iter().fold((0, 0), |(n, h), x| (n + x.0, h + x.1));
    let (nj, hj) = sum(&conf.joint_counts.concat());
    assert_eq!(nj, (truth.len() * JOINT_COUNT) as u64);
    let within = |t: &[Vec3], p: &[Vec3]| {
        t.iter()
            .zip(p)
            .filter(|(t, p)| t.is_finite() && t.distance(**p) < CONFIDENCE_RADIUS_MM)
            .count() as u64
    };
    let refined_joints = refined.joints.as_ref().unwrap();
    let expected_hits: u64 = truth
        .joints
        .iter()
        .zip(refined_joints)
        .map(|(t, p)| within(t, p))
        .sum();
    assert_eq!(hj, expected_hits);
    let (nm, _) = sum(&conf.marker_counts.concat());
    let finite_markers = truth
        .markers
        .iter()
        .flatten()
        .filter(|m| m.is_finite())
        .count();
    assert_eq!(nm, finite_markers as u64);
    // Two runs of predictions (all four cameras, and camera 0 alone) are both counted.
    let camera_0_alone = vec![0b1110u8; truth.len()];
    let both = confidence_tables(
        &truth,
        &[(&pred, None), (&pred, Some(&camera_0_alone))],
        &centres,
        RefineConfig::default(),
    )
    .unwrap();
    assert_eq!(both.samples, 2 * truth.len());
    let (nj2, hj2) = sum(&both.joint_counts.concat());
    assert_eq!(nj2, 2 * nj);
    assert!(
        hj2 < 2 * hj,
        "camera 0 alone: {} of {nj} within 50 mm",
        hj2 - hj
    );
    assert!(confidence_tables(&truth, &[], &centres, RefineConfig::default()).is_err());
    // Markers on two cameras' points end within 50 mm more often than the ones guessed.
    let rate_of = |placement: Placement| {
        let (n, h) = conf
            .marker_counts
            .iter()
            .flat_map(|row| row.iter().enumerate())
            .filter(|(cell, _)| Placement::of_cell(*cell) == placement)
            .fold((0u64, 0u64), |(n, h), (_, c)| (n + c.0, h + c.1));
        assert!(n > 0, "no {placement:?} marker");
        h as f64 / n as f64
    };
    let (two, guessed) = (rate_of(Placement::TwoCameras), rate_of(Placement::Guessed));
    eprintln!(
        "within 50 mm: {two:.3} of the markers on two cameras' points, {guessed:.3} of the guessed"
    );
    assert!(two > guessed + 0.1, "{two:.3} against {guessed:.3}");
    // A cell never seen takes its rate over the other rows.
    let mut counts = vec![[(0u64, 0u64); MARKER_EVIDENCE_CELLS]; 2];
    counts[0][5] = (80, 60);
    counts[1][0] = (100, 10);
    let rates = ConfidenceTables::rates(&counts);
    let overall = 70.0 / 180.0;
    let pooled5 = (60.0 + CONFIDENCE_PRIOR_COUNTS * overall) / (80.0 + CONFIDENCE_PRIOR_COUNTS);
    let own5 = (60.0 + CONFIDENCE_PRIOR_COUNTS * pooled5) / (80.0 + CONFIDENCE_PRIOR_COUNTS);
    assert_eq!(rates[0][5], (own5 * 255.0).round() as u8);
    assert_eq!(rates[1][5], (pooled5 * 255.0).round() as u8);
    assert_eq!(rates[1][7], (overall * 255.0).round() as u8);
    let sha = "0123456789abcdef".repeat(4);
    let source = confidence_source(&conf, "test", &sha);
    assert!(
        source.contains("pub static JOINT_CONFIDENCE")
            && source.contains("pub static MARKER_CONFIDENCE")
            && source.contains(&format!("COUNTED_ON_MODEL_SHA256: &str =\n    \"{sha}\";"))
    );
    // The refined predictions carry the shipped tables' confidences, and the score says
    // how well they came true.
    let scored = evaluate("refined", &truth, &refined).unwrap();
    let jc = scored.joint_confidence.unwrap();
    assert_eq!(jc.keypoints, truth.len() * 17);
    let mc = scored.marker_confidence.unwrap();
    eprintln!(
        "confidence: joints {:.3} mean for {:.3} within 50 mm (skill {:.3}), markers {:.3} for {:.3} (skill {:.3})",
        jc.mean_confidence,
        jc.within_50mm,
        jc.brier_skill,
        mc.mean_confidence,
        mc.within_50mm,
        mc.brier_skill
    );
    // They rank: the markers that ended on their points (within 3 mm) are more confident
    // than the ones that ended more than 50 mm off. (Calibration itself is measured on the
    // real model's val and test predictions, model/README.md.)
    let (mut near, mut far) = ((0.0f64, 0usize), (0.0f64, 0usize));
    for ((t, p), c) in truth
        .markers
        .iter()
        .zip(refined.markers.as_ref().unwrap())
        .zip(refined.marker_confidence.as_ref().unwrap())
    {
        for k in 0..MARKER_COUNT {
            let e = t[k].distance(p[k]);
            let slot = if e < 3.0 {
                &mut near
            } else if e > 50.0 {
                &mut far
            } else {
                continue;
            };
            slot.0 += f64::from(c[k]);
            slot.1 += 1;
        }
    }
    assert!(near.1 > 0 && far.1 > 0, "{near:?} {far:?}");
    let (near, far) = (near.0 / near.1 as f64, far.0 / far.1 as f64);
    assert!(
        near > far + 0.05,
        "confidence {near:.3} on their points, {far:.3} beyond 50 mm"
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn what_refine_cannot_use_is_refused_by_name() {
    let centres = camera_centres(&RigConfig::default_rig().unwrap()).unwrap();
    let out = temp("refine-bad");
    let truth = split(&out);
    // A pose-only model has no markers to label.
    let pose_only = Predictions {
        markers: None,
        joints: Some(vec![[Vec3::ZERO; JOINT_COUNT]; truth.len()]),
        ..Predictions::default()
    };
    let e = refine_predictions(&truth, &pose_only, None, &centres, RefineConfig::default())
        .unwrap_err();
    assert!(e.contains("markers"), "{e}");
    // Predictions of another length (made with --every) are named with both counts.
    let short = Predictions {
        markers: Some(vec![[Vec3::ZERO; MARKER_COUNT]; 3]),
        joints: Some(vec![[Vec3::ZERO; JOINT_COUNT]; 3]),
        ..Predictions::default()
    };
    let e =
        refine_predictions(&truth, &short, None, &centres, RefineConfig::default()).unwrap_err();
    assert!(
        e.contains('3') && e.contains(&truth.len().to_string()),
        "{e}"
    );
    // A 3-camera prediction without the file naming the removed cameras.
    let dir = out.join("pred");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("meta.json"), r#"{"cameras": 3, "every": 1}"#).unwrap();
    let e = dropped_cameras(&dir, truth.len()).unwrap_err();
    assert!(
        e.contains(DROPPED_CAMERAS) && e.contains("3 cameras"),
        "{e}"
    );
    // A mask file of the wrong length.
    std::fs::write(
        dir.join(DROPPED_CAMERAS),
        democap_tools::npy::encode(&[2], &[1u8, 2]).unwrap(),
    )
    .unwrap();
    let e = dropped_cameras(&dir, truth.len()).unwrap_err();
    assert!(e.contains("expected"), "{e}");
    // Four cameras and no file: nothing was removed.
    std::fs::remove_file(dir.join(DROPPED_CAMERAS)).unwrap();
    std::fs::write(dir.join("meta.json"), r#"{"cameras": 4, "every": 1}"#).unwrap();
    assert_eq!(dropped_cameras(&dir, truth.len()).unwrap(), None);
    // The model that made them: refused by name when the meta does not say, or says
    // something that is not a SHA-256; read (lower case) when it does.
    let e = predictions_model_sha256(&dir).unwrap_err();
    assert!(e.contains("meta.json") && e.contains("model_sha256"), "{e}");
    std::fs::write(
        dir.join("meta.json"),
        r#"{"cameras": 4, "model_sha256": "c0ffee"}"#,
    )
    .unwrap();
    let e = predictions_model_sha256(&dir).unwrap_err();
    assert!(e.contains("c0ffee") && e.contains("64 hex"), "{e}");
    let sha = "0123456789ABCDEF".repeat(4);
    std::fs::write(
        dir.join("meta.json"),
        format!(r#"{{"cameras": 4, "model_sha256": "{sha}"}}"#),
    )
    .unwrap();
    assert_eq!(
        predictions_model_sha256(&dir).unwrap(),
        sha.to_ascii_lowercase()
    );
    // Runs of one model count together; of two, they are refused with both named.
    let other = out.join("pred-other");
    std::fs::create_dir_all(&other).unwrap();
    let write_sha = |d: &Path, sha: &str| {
        std::fs::write(
            d.join("meta.json"),
            format!(r#"{{"model_sha256": "{sha}"}}"#),
        )
        .unwrap()
    };
    write_sha(&other, &sha.to_ascii_lowercase());
    assert_eq!(
        one_model_sha256(&[dir.clone(), other.clone()]).unwrap(),
        sha.to_ascii_lowercase()
    );
    write_sha(&other, &"f".repeat(64));
    let e = one_model_sha256(&[dir.clone(), other.clone()]).unwrap_err();
    assert!(
        e.contains("pred-other") && e.contains(&"f".repeat(64)) && e.contains("0123456789abcdef"),
        "{e}"
    );
    assert!(one_model_sha256(&[]).is_err());
    std::fs::remove_file(dir.join("meta.json")).unwrap();
    let e = predictions_model_sha256(&dir).unwrap_err();
    assert!(e.contains("meta.json"), "{e}");
    let e = one_model_sha256(&[other.clone(), dir.clone()]).unwrap_err();
    assert!(e.contains("pred/meta.json"), "{e}");
    // A bad configuration value is named.
    let bad = RefineConfig {
        field_scale_mm: 0.0,
        ..RefineConfig::default()
    };
    let e =
        refine_predictions(&truth, &off_by_centimetres(&truth), None, &centres, bad).unwrap_err();
    assert!(e.contains("field_scale_mm"), "{e}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_split_at_90_hz_is_refined_at_its_rate() {
    let out = temp("refine90");
    let mut truth = split_at(&out, 1, 90.0);
    assert_eq!(truth.fps, 90.0);
    let n = truth.len() as u64;
    assert!(n > 100, "{n} samples");
    let centres = camera_centres(&RigConfig::default_rig().unwrap()).unwrap();
    let pred = off_by_centimetres(&truth);
    // Camera 3 gone from every sample of the clip: lost after a third of a second of
    // following samples (`camera_lost_sets`, 10 at 30 Hz), 30 sets at the split's 90 Hz.
    let without_3 = vec![0b1000u8; truth.len()];
    let sets_lost = |truth: &DatasetTruth| {
        let config = RefineConfig::default();
        let (_, totals) =
            refine_predictions(truth, &pred, Some(&without_3), &centres, config).unwrap();
        totals.camera_lost
    };
    let at_90 = sets_lost(&truth);
    // Told 30 Hz (`democap-eval refine --rate-hz 30`): ten sets, a ninth of a second.
    truth.fps = 30.0;
    assert_eq!((at_90, sets_lost(&truth)), (n - 29, n - 9));
    // A rate the refinement cannot count at is refused, naming the split.
    truth.fps = 0.0;
    let e = refine_predictions(&truth, &pred, None, &centres, RefineConfig::default()).unwrap_err();
    assert!(e.contains("val") && e.contains("frame rate 0 Hz"), "{e}");
    let _ = std::fs::remove_dir_all(&out);
}
