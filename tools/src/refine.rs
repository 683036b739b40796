//! The cameras' rays applied to a split's predictions (`democap-eval refine`): the box's
//! refinement stage (`democap_core::refine`) run on each sample's raw cloud, so its effect
//! is scored by the same eval as the model (model/README.md, "Refinement with the cameras'
//! rays").

use std::path::{Path, PathBuf};

use democap_core::body::{JOINT_COUNT, MARKER_COUNT};
use democap_core::fuse::CloudPoint;
use democap_core::refine::{
    JOINT_EVIDENCE_CELLS, MARKER_EVIDENCE_CELLS, MAX_CAMERAS, RefineConfig, RefineStats, Refiner,
};
use democap_sim::RigConfig;
use glam::Vec3;

pub use crate::eval::CONFIDENCE_RADIUS_MM;
use crate::eval::{DatasetTruth, Predictions};
use crate::npy;

/// File in a predictions folder (written by `democap_model.predict split --cameras 3|2`):
/// uint8 [n], per sample the bit mask of the cameras whose observations were removed.
pub const DROPPED_CAMERAS: &str = "dropped_cameras.npy";

/// The camera centres of a rig, indexed by camera id (the rig's own checks refuse ids of 8
/// and above and ids used twice).
pub fn camera_centres(rig: &RigConfig) -> Result<[Option<Vec3>; MAX_CAMERAS], String> {
    let models = (0..rig.cameras.len())
        .map(|i| rig.camera_model(i).map_err(|e| e.to_string()))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(democap_core::refine::camera_centres(&models))
}

/// The predictions folder's `meta.json`, written by `democap_model.predict`.
const PREDICTIONS_META: &str = "meta.json";

/// The predictions folder's `meta.json`, parsed; `None` where it cannot be read (a folder
/// written by other means), an error naming it where it is not JSON.
fn predictions_meta(dir: &Path) -> Result<Option<serde_json::Value>, String> {
    let path = dir.join(PREDICTIONS_META);
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(None);
    };
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// Reads the predictions folder's dropped-camera masks, if it has them, and checks them
/// against its `meta.json` (a 3- or 2-camera prediction without them cannot be refined: the
/// dropped cameras' points would come back).
pub fn dropped_cameras(dir: &Path, samples: usize) -> Result<Option<Vec<u8>>, String> {
    let cameras = predictions_meta(dir)?.and_then(|meta| meta["cameras"].as_u64());
    let path = dir.join(DROPPED_CAMERAS);
    if !path.exists() {
        return match cameras {
            Some(c) if c < 4 => Err(format!(
                "{}: predictions from {c} cameras but no {DROPPED_CAMERAS} naming the removed ones \
                 (predict them again with the current democap_model.predict)",
                dir.display()
            )),
            _ => Ok(None),
        };
    }
    let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let (shape, masks) =
        npy::decode::<u8>(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
    if shape != [samples] {
        return Err(format!(
            "{}: shape {shape:?}, expected [{samples}] (one mask per predicted sample)",
            path.display()
        ));
    }
    Ok(Some(masks))
}

/// The SHA-256 (hex) of the model file that made the predictions in `dir`, as
/// `democap_model.predict` records it in `meta.json` (`model_sha256`). What is counted on the
/// predictions names the model by it, so that a test can tell when the shipped model changed
/// and the count did not.
pub fn predictions_model_sha256(dir: &Path) -> Result<String, String> {
    let meta_path = dir.join(PREDICTIONS_META);
    let meta = predictions_meta(dir)?
        .ok_or_else(|| format!("{}: missing or unreadable", meta_path.display()))?;
    match meta["model_sha256"].as_str() {
        Some(hex) if hex.len() == 64 && hex.bytes().all(|b| b.is_ascii_hexdigit()) => {
            Ok(hex.to_ascii_lowercase())
        }
        Some(other) => Err(format!(
            "{}: model_sha256 {other:?} is not a SHA-256 (64 hex digits)",
            meta_path.display()
        )),
        None => Err(format!(
            "{}: no model_sha256 naming the model that made these predictions (predict them \
             again with the current democap_model.predict)",
            meta_path.display()
        )),
    }
}

/// The one model that made every predictions folder of `dirs`
/// ([`predictions_model_sha256`]): what is counted on several runs is one model's.
pub fn one_model_sha256(dirs: &[PathBuf]) -> Result<String, String> {
    let mut first: Option<(String, &PathBuf)> = None;
    for dir in dirs {
        let sha = predictions_model_sha256(dir)?;
        match &first {
            Some((model, first_dir)) if *model != sha => {
                return Err(format!(
                    "{} were made by model {sha}, {} by model {model}: count one model's \
                     predictions",
                    dir.display(),
                    first_dir.display()
                ));
            }
            Some(_) => {}
            None => first = Some((sha, dir)),
        }
    }
    first
        .map(|(sha, _)| sha)
        .ok_or_else(|| "no predictions to count".to_string())
}

/// Totals over a split.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RefineTotals {
    pub samples: usize,
    pub triangulated: u64,
    pub single_camera: u64,
    pub labelled: u64,
    pub tracked: u64,
    pub ray_tracked: u64,
    pub segments: u64,
    pub segments_matched: u64,
    pub segments_with_rays: u64,
    pub segment_dropped: u64,
    pub subject_taught: u64,
    /// Frame sets refined with a camera lost (`camera_lost_sets`).
    pub camera_lost: u64,
    /// Of those, the sets with two or more cameras lost.
    pub cameras_lost_two: u64,
    pub overflowed: u64,
}

/// Where each clip's subject calibration starts (`democap_core::refine`, step 11).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SubjectStart {
    /// From the training split's template at each clip's first sample, as a new performer
    /// in the box (the shipped numbers).
    #[default]
    Fresh,
    /// From what a first pass over the same clip taught (its outputs discarded), as a
    /// performer whose calibration was saved from a range-of-motion take and loaded
    /// (`democap run --subject`): the ceiling of what loading a saved calibration gains,
    /// since the teaching take here is the scored one.
    TaughtByTheClip,
}

/// Refines every sample's predicted markers and joints with its raw cloud. Predictions need
/// both markers and joints (the labelling pairs markers; joints follow them).
pub fn refine_predictions(
    split: &DatasetTruth,
    pred: &Predictions,
    dropped: Option<&[u8]>,
    centres: &[Option<Vec3>; MAX_CAMERAS],
    config: RefineConfig,
) -> Result<(Predictions, RefineTotals), String> {
    refine_predictions_from(split, pred, dropped, centres, config, SubjectStart::Fresh)
}

/// [`refine_predictions`] with each clip's subject calibration starting as `start` says.
/// The refined predictions carry the refinement's confidences (`Refiner::joint_confidence`
/// and `marker_confidence`), as the box sends them.
pub fn refine_predictions_from(
    split: &DatasetTruth,
    pred: &Predictions,
    dropped: Option<&[u8]>,
    centres: &[Option<Vec3>; MAX_CAMERAS],
    config: RefineConfig,
    start: SubjectStart,
) -> Result<(Predictions, RefineTotals), String> {
    let mut totals = RefineTotals {
        samples: split.len(),
        ..RefineTotals::default()
    };
    let n = split.len();
    let (mut markers, mut joints) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let (mut marker_confidence, mut joint_confidence) =
        (Vec::with_capacity(n), Vec::with_capacity(n));
    refine_each(split, pred, dropped, centres, config, start, |_, r, s| {
        totals.tracked += u64::from(s.stats.tracked);
        totals.ray_tracked += u64::from(s.stats.ray_tracked);
        totals.segments += u64::from(s.stats.segments);
        totals.segments_matched += u64::from(s.stats.segments_matched);
        totals.segments_with_rays += u64::from(s.stats.segments_with_rays);
        totals.segment_dropped += u64::from(s.stats.segment_dropped);
        totals.subject_taught += u64::from(s.stats.subject_taught);
        totals.camera_lost += u64::from(s.stats.camera_lost());
        totals.cameras_lost_two += u64::from(s.stats.cameras_lost >= 2);
        totals.triangulated += u64::from(s.stats.triangulated);
        totals.single_camera += u64::from(s.stats.single_camera);
        totals.labelled += u64::from(s.stats.labelled);
        totals.overflowed += u64::from(s.stats.overflowed);
        markers.push(s.markers);
        joints.push(s.joints);
        marker_confidence.push(std::array::from_fn(|i| r.marker_confidence(i)));
        joint_confidence.push(std::array::from_fn(|j| r.joint_confidence(j)));
    })?;
    Ok((
        Predictions {
            markers: Some(markers),
            joints: Some(joints),
            marker_confidence: Some(marker_confidence),
            joint_confidence: Some(joint_confidence),
        },
        totals,
    ))
}

/// One refined sample.
#[derive(Clone, Copy, Debug)]
pub struct RefinedSample {
    pub markers: [Vec3; MARKER_COUNT],
    pub joints: [Vec3; JOINT_COUNT],
    pub stats: RefineStats,
}

/// Refines every sample of a split in order, as the box would (tracking within a clip's
/// consecutive samples, the subject calibration afresh with each clip), and hands each to
/// `visit` with its index and the refiner (which holds what it did: labels, evidence).
pub fn refine_each(
    split: &DatasetTruth,
    pred: &Predictions,
    dropped: Option<&[u8]>,
    centres: &[Option<Vec3>; MAX_CAMERAS],
    config: RefineConfig,
    start: SubjectStart,
    mut visit: impl FnMut(usize, &Refiner, RefinedSample),
) -> Result<(), String> {
    config.validate().map_err(|e| e.to_string())?;
    let (Some(markers), Some(joints)) = (&pred.markers, &pred.joints) else {
        return Err(
            "refine needs predicted markers and joints (a pose-only model has no markers to label)"
                .into(),
        );
    };
    if markers.len() != split.len() || joints.len() != split.len() {
        return Err(format!(
            "{} predicted samples for a split of {} (use --every as the predictions did)",
            markers.len(),
            split.len()
        ));
    }
    let mut refiner = Box::new(Refiner::new(config));
    // The box is told its rig's rate: here the split's.
    refiner
        .set_frame_rate_hz(split.fps)
        .map_err(|e| format!("split {}: {e}", split.split))?;
    let mut cloud = Vec::new();
    // Sample `i` refined; its markers, joints and what the refinement did.
    let mut refine_sample = |refiner: &mut Refiner, i: usize| {
        let drop = dropped.map_or(0, |d| d[i]);
        cloud.clear();
        for (p, m) in split.clouds[i].iter().zip(&split.cloud_camera_masks[i]) {
            cloud.push(CloudPoint {
                position_world_mm: *p,
                camera_mask: *m,
                observation_count: m.count_ones() as u8,
            });
        }
        // As the prediction removed them: points only the dropped cameras saw, unless that
        // leaves nothing (democap_model.data.Dataset.clouds).
        if drop != 0 && cloud.iter().any(|p| p.camera_mask & !drop != 0) {
            cloud.retain(|p| p.camera_mask & !drop != 0);
        }
        let mut m: [Vec3; MARKER_COUNT] = markers[i];
        let mut j: [Vec3; JOINT_COUNT] = joints[i];
        // Tracking carries labels over between consecutive samples of one clip only (its
        // consecutive frames at the split's rate; not across `--every` gaps).
        let follows = i > 0
            && split.clip[i] == split.clip[i - 1]
            && split.sample_index[i] == split.sample_index[i - 1] + 1;
        let stats = refiner.refine(&cloud, centres, &mut m, &mut j, follows);
        RefinedSample {
            markers: m,
            joints: j,
            stats,
        }
    };
    for i in 0..split.len() {
        // A clip is one subject's take: what the fits learnt of a subject starts afresh
        // with each clip, as for a new subject in the box.
        if i == 0 || split.clip[i] != split.clip[i - 1] {
            refiner.forget_subject();
            if start == SubjectStart::TaughtByTheClip {
                let end = (i..split.len())
                    .find(|&k| split.clip[k] != split.clip[i])
                    .unwrap_or(split.len());
                for k in i..end {
                    refine_sample(&mut refiner, k);
                }
            }
        }
        let s = refine_sample(&mut refiner, i);
        visit(i, &refiner, s);
    }
    Ok(())
}

/// The refinement's confidence tables (`democap_core::refine::{JOINT_CONFIDENCE,
/// MARKER_CONFIDENCE}`) counted on a split's refined predictions: per joint or marker and
/// evidence cell, how many there were and how many of them ended within 50 mm of the truth.
#[derive(Clone, Debug)]
pub struct ConfidenceTables {
    pub samples: usize,
    pub joint_counts: Vec<[(u64, u64); JOINT_EVIDENCE_CELLS]>,
    pub marker_counts: Vec<[(u64, u64); MARKER_EVIDENCE_CELLS]>,
}

/// Counts of a cell pooled with this many pseudo-counts of the cell's rate over every joint
/// (or marker), so a rare cell of one joint leans on the others'.
pub const CONFIDENCE_PRIOR_COUNTS: f64 = 20.0;

impl ConfidenceTables {
    /// The tables' rates, 0..255: each cell's hits over its count, pooled with the rate of
    /// that cell over all rows ([`CONFIDENCE_PRIOR_COUNTS`]), itself pooled with the rate of
    /// every cell of the rows.
    pub fn rates<const C: usize>(counts: &[[(u64, u64); C]]) -> Vec<[u8; C]> {
        let (all_n, all_h) = counts
            .iter()
            .flatten()
            .fold((0u64, 0u64), |(n, h), c| (n + c.0, h + c.1));
        let overall = if all_n == 0 {
            0.0
        } else {
            all_h as f64 / all_n as f64
        };
        let a = CONFIDENCE_PRIOR_COUNTS;
        let pooled: [f64; C] = std::array::from_fn(|k| {
            let (n, h) = counts
                .iter()
                .fold((0u64, 0u64), |(n, h), row| (n + row[k].0, h + row[k].1));
            (h as f64 + a * overall) / (n as f64 + a)
        });
        counts
            .iter()
            .map(|row| {
                std::array::from_fn(|k| {
                    let (n, h) = row[k];
                    let p = (h as f64 + a * pooled[k]) / (n as f64 + a);
                    (p * 255.0).round().clamp(0.0, 255.0) as u8
                })
            })
            .collect()
    }
}

/// Counts [`ConfidenceTables`] on `split`'s predictions refined with `config`: each of
/// `runs` (predictions, and the cameras each sample's prediction had removed) counted in
/// turn, so the tables can hold frame sets from all four cameras and from fewer.
pub fn confidence_tables(
    split: &DatasetTruth,
    runs: &[(&Predictions, Option<&[u8]>)],
    centres: &[Option<Vec3>; MAX_CAMERAS],
    config: RefineConfig,
) -> Result<ConfidenceTables, String> {
    if split.is_empty() {
        return Err(format!("the {} split has no samples to count", split.split));
    }
    if runs.is_empty() {
        return Err("no predictions to count the confidence tables on".into());
    }
    let mut t = ConfidenceTables {
        samples: split.len() * runs.len(),
        joint_counts: vec![[(0, 0); JOINT_EVIDENCE_CELLS]; JOINT_COUNT],
        marker_counts: vec![[(0, 0); MARKER_EVIDENCE_CELLS]; MARKER_COUNT],
    };
    let count = |c: &mut (u64, u64), truth: Vec3, at: Vec3| {
        if truth.is_finite() && at.is_finite() {
            c.0 += 1;
            c.1 += u64::from(truth.distance(at) < CONFIDENCE_RADIUS_MM);
        }
    };
    for (pred, dropped) in runs {
        refine_each(
            split,
            pred,
            *dropped,
            centres,
            config,
            SubjectStart::Fresh,
            |i, r, s| {
                for j in 0..JOINT_COUNT {
                    count(
                        &mut t.joint_counts[j][r.joint_evidence(j)],
                        split.joints[i][j],
                        s.joints[j],
                    );
                }
                for k in 0..MARKER_COUNT {
                    count(
                        &mut t.marker_counts[k][r.marker_evidence(k)],
                        split.markers[i][k],
                        s.markers[k],
                    );
                }
            },
        )?;
    }
    Ok(t)
}

/// The Rust source of `firmware/core/src/refine/confidence.rs` for `t`; `how` is the command
/// that made it, `model_sha256` the model file that made the predictions it counted
/// ([`predictions_model_sha256`]).
pub fn confidence_source(t: &ConfidenceTables, how: &str, model_sha256: &str) -> String {
    fn rows<const C: usize>(rates: &[[u8; C]]) -> String {
        rates
            .iter()
            .map(|r| {
                let cells: Vec<String> = r.iter().map(|c| format!("{c:3}")).collect();
                format!("    [{}],\n", cells.join(", "))
            })
            .collect()
    }
    let joints = ConfidenceTables::rates(&t.joint_counts);
    let markers = ConfidenceTables::rates(&t.marker_counts);
    let (n_j, n_m) = (
        t.joint_counts.iter().flatten().map(|c| c.0).sum::<u64>(),
        t.marker_counts.iter().flatten().map(|c| c.0).sum::<u64>(),
    );
    format!(
        "//! The refinement's confidence tables (step 13): generated, do not edit. Made by\n\
         //! `{how}`\n\
         //! (`democap_tools::refine::confidence_tables`, {} samples: {n_j} joints and {n_m}\n\
         //! markers), with the refinement's default settings. Each entry is how often a joint\n\
         //! or marker in that evidence cell ended within 50 mm of the truth, times 255, pooled\n\
         //! with the cell's rate over every joint or marker ({} counts).\n\
         \n\
         use super::{{JOINT_EVIDENCE_CELLS, MARKER_EVIDENCE_CELLS}};\n\
         use crate::body::{{JOINT_COUNT, MARKER_COUNT}};\n\
         \n\
         /// The SHA-256 of the model file whose predictions were counted (their `meta.json`);\n\
         /// `model/tests/tract_check.rs` checks it is the shipped int8 model's.\n\
         pub const COUNTED_ON_MODEL_SHA256: &str =\n    \"{model_sha256}\";\n\
         \n\
         /// `JOINT_CONFIDENCE[joint][cell]`: the chance a joint in that evidence cell is within\n\
         /// 50 mm, 0..255 ([`super::JOINT_EVIDENCE_CELLS`]).\n\
         #[rustfmt::skip]\n\
         pub static JOINT_CONFIDENCE: [[u8; JOINT_EVIDENCE_CELLS]; JOINT_COUNT] = [\n{}];\n\
         \n\
         /// `MARKER_CONFIDENCE[marker][cell]`: the chance a marker in that evidence cell is\n\
         /// within 50 mm, 0..255 ([`super::MARKER_EVIDENCE_CELLS`]).\n\
         #[rustfmt::skip]\n\
         pub static MARKER_CONFIDENCE: [[u8; MARKER_EVIDENCE_CELLS]; MARKER_COUNT] = [\n{}];\n",
        t.samples,
        CONFIDENCE_PRIOR_COUNTS,
        rows(&joints),
        rows(&markers)
    )
}

/// The refinement's tables (`democap_core::refine::{VISIBILITY, MARKER_MARKER_MM,
/// JOINT_MARKER_MM}`) counted on a split.
#[derive(Clone, Debug)]
pub struct RefineTables {
    pub samples: usize,
    /// Per marker and [`democap_core::refine::yaw_bin`] of a camera's direction from the
    /// body (its true joints): the share of samples where that camera saw the marker, with
    /// one seen and one unseen sample added to every cell (so no cell is 0 or 1). Every
    /// camera counts in the bin it stands in.
    pub visibility: Vec<[f64; democap_core::refine::YAW_BINS]>,
    /// Mean distance between two markers over the samples where both are known, mm.
    pub marker_marker_mm: Vec<[f64; MARKER_COUNT]>,
    /// Mean distance from a joint to a marker, mm.
    pub joint_marker_mm: Vec<[f64; MARKER_COUNT]>,
    /// Per marker: the segment (joint id of its bone in the simulator's placement) it is
    /// fixed on.
    pub marker_segment: Vec<u8>,
    /// Per marker: its place in its segment's template (Procrustes mean of the segment's
    /// markers over the samples), mm.
    pub marker_template_mm: Vec<[f64; 3]>,
    /// The joints that keep their place in a segment's template within `SEGMENT_SPREAD_MM`
    /// RMS: (segment, joint, place, RMS spread mm).
    pub segment_joints: Vec<(u8, u8, [f64; 3], f64)>,
}

/// Joints that stray farther than this from their place in a segment's template are not
/// listed as fixed on it, mm RMS.
pub const SEGMENT_SPREAD_MM: f64 = 30.0;

/// Every `SEGMENT_EVERY`th sample makes the segment templates.
const SEGMENT_EVERY: usize = 4;

/// Generalized Procrustes per segment: the templates of [`RefineTables`].
#[allow(clippy::type_complexity)]
fn segment_templates(
    truth: &DatasetTruth,
) -> Result<(Vec<u8>, Vec<[f64; 3]>, Vec<(u8, u8, [f64; 3], f64)>), String> {
    use democap_core::refine::fit_similarity;
    let marker_segment: Vec<u8> = democap_sim::placement::PLACEMENT
        .iter()
        .map(|p| p.parent as u8)
        .collect();
    let mut template = vec![[0.0f64; 3]; MARKER_COUNT];
    let mut joints = Vec::new();
    let samples: Vec<usize> = (0..truth.len())
        .step_by(SEGMENT_EVERY)
        .filter(|&s| {
            truth.markers[s].iter().all(|m| m.is_finite())
                && truth.joints[s].iter().all(|j| j.is_finite())
        })
        .collect();
    let Some(&first) = samples.first() else {
        return Err("no sample with every marker and joint known".into());
    };
    for segment in 0..JOINT_COUNT as u8 {
        let members: Vec<usize> = (0..MARKER_COUNT)
            .filter(|&i| marker_segment[i] == segment)
            .collect();
        if members.len() < 3 {
            continue;
        }
        // Start from the first sample, centred; align every sample to the mean, average,
        // recentre, and keep the mean's size at the samples' mean size.
        let centre = |pts: &[Vec3]| pts.iter().copied().sum::<Vec3>() / pts.len() as f32;
        let of = |s: usize| {
            members
                .iter()
                .map(|&i| truth.markers[s][i])
                .collect::<Vec<_>>()
        };
        let size = |pts: &[Vec3]| {
            let c = centre(pts);
            (pts.iter().map(|p| p.distance_squared(c)).sum::<f32>() / pts.len() as f32).sqrt()
        };
        // Sample s's markers mapped onto `mean` (a similarity fit).
        let align = |s: usize, mean: &[Vec3]| {
            fit_similarity(of(s).into_iter().zip(mean.iter().copied()), true)
                .ok_or_else(|| format!("segment {segment}: no fit in sample {s}"))
        };
        let mean_size = samples.iter().map(|&s| size(&of(s))).sum::<f32>() / samples.len() as f32;
        let mut mean: Vec<Vec3> = {
            let p = of(first);
            let c = centre(&p);
            p.iter().map(|q| *q - c).collect()
        };
        for _round in 0..5 {
            let mut sum = vec![Vec3::ZERO; members.len()];
            for &s in &samples {
                let fit = align(s, &mean)?;
                for (acc, q) in sum.iter_mut().zip(of(s)) {
                    *acc += fit.apply(q);
                }
            }
            let avg: Vec<Vec3> = sum.iter().map(|v| *v / samples.len() as f32).collect();
            let c = centre(&avg);
            let k = mean_size / size(&avg).max(1e-6);
            mean = avg.iter().map(|v| (*v - c) * k).collect();
        }
        // Each sample mapped onto the final mean: the joints' places are their mean there,
        // and their spread the RMS about it.
        let fits = samples
            .iter()
            .map(|&s| align(s, &mean))
            .collect::<Result<Vec<_>, _>>()?;
        for (slot, &i) in members.iter().enumerate() {
            template[i] = mean[slot].to_array().map(f64::from);
        }
        for j in 0..JOINT_COUNT {
            let placed: Vec<Vec3> = samples
                .iter()
                .zip(&fits)
                .map(|(&s, fit)| fit.apply(truth.joints[s][j]))
                .collect();
            let c = centre(&placed);
            let spread = (placed
                .iter()
                .map(|p| f64::from(p.distance_squared(c)))
                .sum::<f64>()
                / placed.len() as f64)
                .sqrt();
            if spread < SEGMENT_SPREAD_MM {
                joints.push((segment, j as u8, c.to_array().map(f64::from), spread));
            }
        }
    }
    Ok((marker_segment, template, joints))
}

/// Adds each known distance from `from[a]` to `to[b]` to `sums[a][b]` (sum, count).
fn add_distances(
    sums: &mut [[(f64, u64); MARKER_COUNT]],
    from: &[Vec3],
    to: &[Vec3; MARKER_COUNT],
) {
    for (row, a) in sums.iter_mut().zip(from) {
        for (cell, b) in row.iter_mut().zip(to) {
            let d = a.distance(*b);
            if d.is_finite() {
                cell.0 += f64::from(d);
                cell.1 += 1;
            }
        }
    }
}

/// Counts [`RefineTables`] on the split in `dir` (the training split).
pub fn refine_tables(
    dir: &Path,
    centres: &[Option<Vec3>; MAX_CAMERAS],
) -> Result<RefineTables, String> {
    use democap_core::refine::{YAW_BINS, body_forward, yaw_bin};
    // The load checks `marker_seen_by.npy`'s shape against the split's samples.
    let truth = DatasetTruth::load(dir)?;
    let n = truth.len();
    if n == 0 {
        return Err(format!("{}: the split has no samples", dir.display()));
    }
    let (marker_segment, marker_template_mm, segment_joints) =
        segment_templates(&truth).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut seen_count = vec![[0u64; YAW_BINS]; MARKER_COUNT];
    let mut total = [0u64; YAW_BINS];
    let mut mm = vec![[(0.0f64, 0u64); MARKER_COUNT]; MARKER_COUNT];
    let mut jm = vec![[(0.0f64, 0u64); MARKER_COUNT]; JOINT_COUNT];
    for (s, (j, m)) in truth.joints.iter().zip(&truth.markers).enumerate() {
        let forward = body_forward(j);
        for (c, centre) in centres.iter().enumerate() {
            let Some(centre) = centre else { continue };
            let Some(b) = yaw_bin(forward, j[democap_core::body::joint::HIPS], *centre) else {
                continue;
            };
            total[b] += 1;
            for (k, count) in seen_count.iter_mut().enumerate() {
                if truth.marker_seen_by[s][k] & (1 << c) != 0 {
                    count[b] += 1;
                }
            }
        }
        add_distances(&mut mm, m, m);
        add_distances(&mut jm, j, m);
    }
    let mean = |rows: Vec<[(f64, u64); MARKER_COUNT]>,
                what: &str|
     -> Result<Vec<[f64; MARKER_COUNT]>, String> {
        rows.iter()
            .enumerate()
            .map(|(a, row)| {
                let mut out = [0.0; MARKER_COUNT];
                for (b, (sum, count)) in row.iter().enumerate() {
                    if *count == 0 {
                        return Err(format!(
                            "{}: no sample knows {what} {a} and marker {b}",
                            dir.display()
                        ));
                    }
                    out[b] = sum / *count as f64;
                }
                Ok(out)
            })
            .collect()
    };
    Ok(RefineTables {
        samples: n,
        visibility: seen_count
            .iter()
            .map(|row| std::array::from_fn(|b| (row[b] as f64 + 1.0) / (total[b] as f64 + 2.0)))
            .collect(),
        marker_marker_mm: mean(mm, "marker")?,
        joint_marker_mm: mean(jm, "joint")?,
        marker_segment,
        marker_template_mm,
        segment_joints,
    })
}

/// The tables as the Rust source of `firmware/core/src/refine/tables.rs`.
pub fn tables_source(t: &RefineTables, how: &str) -> String {
    fn rows<const N: usize>(s: &mut String, rows: &[[f64; N]], digits: usize) {
        for row in rows {
            let cells: Vec<String> = row.iter().map(|v| format!("{v:.digits$}")).collect();
            s.push_str(&format!("    [{}],\n", cells.join(", ")));
        }
    }
    let mut s = String::new();
    s.push_str("//! The refinement's tables: generated, do not edit. Made by\n");
    s.push_str(&format!("//! `{how}`\n"));
    s.push_str(&format!(
        "//! (`democap_tools::refine::refine_tables`, {} samples), in the body's marker and joint order.\n\n",
        t.samples
    ));
    s.push_str(
        "use super::segment::SegmentJoint;\nuse crate::body::{JOINT_COUNT, MARKER_COUNT};\n\n",
    );
    s.push_str(
        "/// Directions from the body, 30 degrees each.\npub const YAW_BINS: usize = 12;\n\n",
    );
    s.push_str("/// `VISIBILITY[marker][bin]`: how often a camera in that direction from the body sees\n/// the marker.\n");
    s.push_str("#[rustfmt::skip]\npub const VISIBILITY: [[f32; YAW_BINS]; MARKER_COUNT] = [\n");
    rows(&mut s, &t.visibility, 4);
    s.push_str("];\n\n/// `MARKER_MARKER_MM[a][b]`: mean distance between markers a and b, mm.\n");
    s.push_str(
        "#[rustfmt::skip]\npub const MARKER_MARKER_MM: [[f32; MARKER_COUNT]; MARKER_COUNT] = [\n",
    );
    rows(&mut s, &t.marker_marker_mm, 1);
    s.push_str("];\n\n/// `JOINT_MARKER_MM[j][m]`: mean distance from joint j to marker m, mm.\n");
    s.push_str(
        "#[rustfmt::skip]\npub const JOINT_MARKER_MM: [[f32; MARKER_COUNT]; JOINT_COUNT] = [\n",
    );
    rows(&mut s, &t.joint_marker_mm, 1);
    s.push_str(
        "];\n\n/// `MARKER_SEGMENT[m]`: the segment (joint id of its bone) marker m is fixed on.\n",
    );
    let segs: Vec<String> = t.marker_segment.iter().map(|v| v.to_string()).collect();
    s.push_str(&format!(
        "#[rustfmt::skip]\npub const MARKER_SEGMENT: [u8; MARKER_COUNT] = [{}];\n\n",
        segs.join(", ")
    ));
    s.push_str("/// `MARKER_TEMPLATE_MM[m]`: marker m's place in its segment's template, mm (segments\n/// of fewer than three markers have none: zero).\n");
    s.push_str("#[rustfmt::skip]\npub const MARKER_TEMPLATE_MM: [[f32; 3]; MARKER_COUNT] = [\n");
    rows(&mut s, &t.marker_template_mm, 2);
    s.push_str("];\n\n/// The joints fixed on a segment, with their places in its template.\n");
    s.push_str("#[rustfmt::skip]\npub const SEGMENT_JOINTS: &[SegmentJoint] = &[\n");
    for (g, j, p, spread) in &t.segment_joints {
        s.push_str(&format!(
            "    SegmentJoint {{ segment: {g}, joint: {j}, template_mm: [{:.2}, {:.2}, {:.2}], spread_mm: {spread:.2} }},\n",
            p[0], p[1], p[2]
        ));
    }
    s.push_str("];\n");
    s
}
