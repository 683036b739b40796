//! The evaluation library: DeMoCap's metrics (`shared/docs/method.md`, Sect. 5.2.1) on a
//! dataset split, for predictions from any source (the model, baselines, the live box).
//!
//! - MPJPE / MPMPE: mean Euclidean error per joint / marker (mm).
//! - RMS-PJPE / RMS-PMPE: per frame sqrt(mean squared error over keypoints), then the mean.
//! - PCK3D at a: share of keypoints with error < a; the headline is a = 50 mm ("mAP@50mm");
//!   the curve runs 0-150 mm in 5 mm steps and its area is the trapezoid area over 150 mm.
//! - MPJAE / RMS-PJAE: angle between true and predicted joint orientation,
//!   theta = acos(2 <q_gt, q>^2 - 1), degrees. The true orientation is from bone directions
//!   and the segment's markers (`democap_sim::placement::joint_orientations`, stored in the
//!   split); the predicted one is what the box streams for the predicted joints
//!   (`democap_sim::placement::skeleton_joint_orientations`: the same definition applied to
//!   the markers the placement puts on them).
//! - Joint metrics use the 17 joints without the toes.
//!
//! A true keypoint that is NaN (missing in the source) is left out. A predicted keypoint
//! that is NaN is a *missing prediction*: it counts as a failure in PCK, is left out of the
//! means, and is counted in `missing`.

use std::collections::BTreeMap;
use std::path::Path;

use democap_core::body::{JOINT_COUNT, JOINT_NAMES, MARKER_COUNT, joint};
use democap_sim::placement::skeleton_joint_orientations;
use glam::{Quat, Vec3};
use serde::Serialize;
use serde_json::Value;

use crate::npy;

/// The 17 joints of the joint metrics (all but the toes; the box's status scores the same).
pub const EVAL_JOINTS: [usize; 17] = democap_core::body::SCORED_JOINTS;

/// PCK thresholds of the curve, mm.
pub fn pck_thresholds_mm() -> Vec<f32> {
    (0..=30).map(|i| i as f32 * 5.0).collect()
}

/// Position metrics of one kind of keypoint.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PositionMetrics {
    pub mean_mm: f64,
    pub rms_mm: f64,
    pub pck50: f64,
    pub pck_curve: Vec<(f32, f64)>,
    pub pck_auc: f64,
    pub keypoints: usize,
    pub missing: usize,
}

/// Position metrics from per-frame errors (`None` = missing prediction).
pub fn position_metrics(frames: &[Vec<Option<f32>>]) -> PositionMetrics {
    let thresholds = pck_thresholds_mm();
    let mut sum = 0.0f64;
    let mut n = 0usize;
    let mut missing = 0usize;
    let mut rms_sum = 0.0f64;
    let mut rms_frames = 0usize;
    let mut below = vec![0usize; thresholds.len()];
    let mut below50 = 0usize;
    let mut total = 0usize;
    for f in frames {
        let mut sq = 0.0f64;
        let mut k = 0usize;
        for e in f {
            total += 1;
            match e {
                Some(e) => {
                    sum += *e as f64;
                    n += 1;
                    sq += (*e as f64).powi(2);
                    k += 1;
                    if *e < 50.0 {
                        below50 += 1;
                    }
                    for (b, t) in below.iter_mut().zip(&thresholds) {
                        if e < t {
                            *b += 1;
                        }
                    }
                }
                None => missing += 1,
            }
        }
        if k > 0 {
            rms_sum += (sq / k as f64).sqrt();
            rms_frames += 1;
        }
    }
    let share = |c: usize| {
        if total == 0 {
            f64::NAN
        } else {
            c as f64 / total as f64
        }
    };
    let curve: Vec<(f32, f64)> = thresholds
        .iter()
        .zip(&below)
        .map(|(t, b)| (*t, share(*b)))
        .collect();
    let mut area = 0.0;
    for w in curve.windows(2) {
        area += 0.5 * (w[0].1 + w[1].1) * (w[1].0 - w[0].0) as f64;
    }
    let span = (thresholds[thresholds.len() - 1] - thresholds[0]) as f64;
    PositionMetrics {
        mean_mm: if n == 0 { f64::NAN } else { sum / n as f64 },
        rms_mm: if rms_frames == 0 {
            f64::NAN
        } else {
            rms_sum / rms_frames as f64
        },
        pck50: share(below50),
        pck_curve: curve,
        pck_auc: area / span,
        keypoints: total,
        missing,
    }
}

/// Angle between two orientations, degrees: acos(2 <a, b>^2 - 1).
pub fn angle_deg(a: Quat, b: Quat) -> f64 {
    let d = a.x as f64 * b.x as f64
        + a.y as f64 * b.y as f64
        + a.z as f64 * b.z as f64
        + a.w as f64 * b.w as f64;
    (2.0 * d * d - 1.0).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Orientation metrics.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AngleMetrics {
    pub mean_deg: f64,
    pub rms_deg: f64,
}

/// MPJAE and RMS-PJAE from per-frame angles.
pub fn angle_metrics(frames: &[Vec<f64>]) -> AngleMetrics {
    let all: Vec<f64> = frames.iter().flatten().copied().collect();
    let mean = all.iter().sum::<f64>() / all.len().max(1) as f64;
    let rms: Vec<f64> = frames
        .iter()
        .filter(|f| !f.is_empty())
        .map(|f| (f.iter().map(|a| a * a).sum::<f64>() / f.len() as f64).sqrt())
        .collect();
    AngleMetrics {
        mean_deg: if all.is_empty() { f64::NAN } else { mean },
        rms_deg: if rms.is_empty() {
            f64::NAN
        } else {
            rms.iter().sum::<f64>() / rms.len() as f64
        },
    }
}

/// The truth of a dataset split.
#[derive(Clone, Debug)]
pub struct DatasetTruth {
    pub split: String,
    pub markers: Vec<[Vec3; MARKER_COUNT]>,
    pub joints: Vec<[Vec3; JOINT_COUNT]>,
    pub orientations: Vec<[Quat; JOINT_COUNT]>,
    /// Per sample: the clip's content label (the action).
    pub action: Vec<String>,
    /// The raw clouds (for baselines): per sample its points.
    pub clouds: Vec<Vec<Vec3>>,
    /// Per sample, per raw cloud point: bit c set when camera c saw it.
    pub cloud_camera_masks: Vec<Vec<u8>>,
    /// Per sample: its clip (index into the index's clips) and its index in the whole split
    /// (samples of one clip are its consecutive frames at the split's rate).
    pub clip: Vec<i32>,
    pub sample_index: Vec<usize>,
    /// Per sample, per marker: bit c set when camera c observed it (`marker_seen_by.npy`).
    pub marker_seen_by: Vec<[u8; MARKER_COUNT]>,
    /// The rate of a clip's consecutive samples (`index.json`'s `fps`), Hz.
    pub fps: f32,
}

fn read_npy<T: npy::Element>(dir: &Path, name: &str) -> Result<(Vec<usize>, Vec<T>), String> {
    let path = dir.join(name);
    let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    npy::decode(&bytes).map_err(|e| format!("{}: {e}", path.display()))
}

fn rows<const N: usize>(data: &[f32], what: &str) -> Result<Vec<[Vec3; N]>, String> {
    if !data.len().is_multiple_of(3 * N) {
        return Err(format!("{what}: length is not a multiple of {N} x 3"));
    }
    Ok(data
        .chunks_exact(3 * N)
        .map(|c| std::array::from_fn(|k| Vec3::new(c[3 * k], c[3 * k + 1], c[3 * k + 2])))
        .collect())
}

impl DatasetTruth {
    /// Reads a split written by `democap-dataset`.
    pub fn load(dir: &Path) -> Result<Self, String> {
        let index_path = dir.join("index.json");
        let index: Value = serde_json::from_str(
            &std::fs::read_to_string(&index_path)
                .map_err(|e| format!("{}: {e}", index_path.display()))?,
        )
        .map_err(|e| format!("{}: {e}", index_path.display()))?;
        let fps = index["fps"]
            .as_f64()
            .filter(|f| f.is_finite() && *f > 0.0)
            .ok_or_else(|| {
                format!(
                    "{}: fps is {}: the samples' rate must be a positive number",
                    index_path.display(),
                    index["fps"]
                )
            })? as f32;
        let (_, m) = read_npy(dir, "markers_mm.npy")?;
        let (_, j) = read_npy(dir, "joints_mm.npy")?;
        let (_, q) = read_npy(dir, "joint_orientations_xyzw.npy")?;
        let markers = rows::<MARKER_COUNT>(&m, "markers_mm.npy")?;
        let joints = rows::<JOINT_COUNT>(&j, "joints_mm.npy")?;
        let orientations: Vec<[Quat; JOINT_COUNT]> = q
            .chunks_exact(4 * JOINT_COUNT)
            .map(|c| {
                std::array::from_fn(|k| {
                    Quat::from_xyzw(c[4 * k], c[4 * k + 1], c[4 * k + 2], c[4 * k + 3])
                })
            })
            .collect();
        let n = markers.len();
        if joints.len() != n || orientations.len() != n {
            return Err(format!(
                "{}: arrays disagree on the sample count",
                dir.display()
            ));
        }
        let (_, clip_of) = read_npy::<i32>(dir, "sample_clip.npy")?;
        let clips = index["clips"].as_array().cloned().unwrap_or_default();
        let action = clip_of
            .iter()
            .map(|c| {
                clips
                    .get(*c as usize)
                    .and_then(|v| v["content"].as_str())
                    .unwrap_or("?")
                    .to_string()
            })
            .collect::<Vec<_>>();
        if action.len() != n {
            return Err(format!(
                "{}: sample_clip.npy has the wrong length",
                dir.display()
            ));
        }
        let (_, offsets) = read_npy::<i64>(dir, "cloud_offsets.npy")?;
        let (_, pts) = read_npy(dir, "cloud_points_mm.npy")?;
        if offsets.len() != n + 1 || offsets.last().copied().unwrap_or(0) as usize * 3 != pts.len()
        {
            return Err(format!(
                "{}: cloud offsets and points disagree",
                dir.display()
            ));
        }
        let (_, masks) = read_npy::<u8>(dir, "cloud_camera_mask.npy")?;
        if masks.len() * 3 != pts.len() {
            return Err(format!(
                "{}: cloud_camera_mask.npy has {} entries for {} points",
                dir.display(),
                masks.len(),
                pts.len() / 3
            ));
        }
        let (seen_shape, seen) = read_npy::<u8>(dir, "marker_seen_by.npy")?;
        if seen_shape != [n, MARKER_COUNT] {
            return Err(format!(
                "{}: marker_seen_by.npy has shape {seen_shape:?}, expected [{n}, {MARKER_COUNT}]",
                dir.display()
            ));
        }
        let marker_seen_by = seen
            .chunks_exact(MARKER_COUNT)
            .map(|c| std::array::from_fn(|k| c[k]))
            .collect();
        let cloud_camera_masks = offsets
            .windows(2)
            .map(|w| masks[w[0] as usize..w[1] as usize].to_vec())
            .collect();
        let clouds = offsets
            .windows(2)
            .map(|w| {
                pts[w[0] as usize * 3..w[1] as usize * 3]
                    .chunks_exact(3)
                    .map(|c| Vec3::new(c[0], c[1], c[2]))
                    .collect()
            })
            .collect();
        Ok(Self {
            split: index["split"].as_str().unwrap_or("?").to_string(),
            markers,
            joints,
            orientations,
            action,
            clouds,
            cloud_camera_masks,
            clip: clip_of,
            sample_index: (0..n).collect(),
            marker_seen_by,
            fps,
        })
    }

    pub fn len(&self) -> usize {
        self.markers.len()
    }

    /// Every `stride`-th sample (0, stride, 2 stride, ...): a fixed subset for runs too costly to
    /// score on the whole split (the ablations). The split is named `val/4` for stride 4.
    pub fn every(self, stride: usize) -> Result<Self, String> {
        if stride == 0 {
            return Err("--every 0: the stride must be at least 1".into());
        }
        if stride == 1 {
            return Ok(self);
        }
        fn pick<T>(v: Vec<T>, stride: usize) -> Vec<T> {
            v.into_iter().step_by(stride).collect()
        }
        Ok(Self {
            split: format!("{}/{stride}", self.split),
            markers: pick(self.markers, stride),
            joints: pick(self.joints, stride),
            orientations: pick(self.orientations, stride),
            action: pick(self.action, stride),
            clouds: pick(self.clouds, stride),
            cloud_camera_masks: pick(self.cloud_camera_masks, stride),
            clip: pick(self.clip, stride),
            sample_index: pick(self.sample_index, stride),
            marker_seen_by: pick(self.marker_seen_by, stride),
            fps: self.fps / stride as f32,
        })
    }

    pub fn is_empty(&self) -> bool {
        self.markers.is_empty()
    }
}

/// Predictions for a split: predicted markers and/or joints per sample (files
/// `pred_markers_mm.npy` [n, 53, 3] and `pred_joints_mm.npy` [n, 19, 3]; either may be absent),
/// and optionally how likely each is within 50 mm of the truth, as the box sends it
/// (`pred_marker_confidence.npy` [n, 53] and `pred_joint_confidence.npy` [n, 19], 0..1:
/// `democap-eval refine` writes them from the refinement's evidence).
#[derive(Clone, Debug, Default)]
pub struct Predictions {
    pub markers: Option<Vec<[Vec3; MARKER_COUNT]>>,
    pub joints: Option<Vec<[Vec3; JOINT_COUNT]>>,
    pub marker_confidence: Option<Vec<[f32; MARKER_COUNT]>>,
    pub joint_confidence: Option<Vec<[f32; JOINT_COUNT]>>,
}

pub const PRED_MARKERS: &str = "pred_markers_mm.npy";
pub const PRED_JOINTS: &str = "pred_joints_mm.npy";
pub const PRED_MARKER_CONFIDENCE: &str = "pred_marker_confidence.npy";
pub const PRED_JOINT_CONFIDENCE: &str = "pred_joint_confidence.npy";

/// An optional [n, N] confidence file of a predictions folder, each value in 0..1.
fn load_confidence<const N: usize>(
    dir: &Path,
    name: &str,
) -> Result<Option<Vec<[f32; N]>>, String> {
    if !dir.join(name).exists() {
        return Ok(None);
    }
    let (shape, d) = read_npy::<f32>(dir, name)?;
    if shape.len() != 2 || shape[1] != N {
        return Err(format!("{name}: shape {shape:?}, expected [n, {N}]"));
    }
    if let Some(bad) = d.iter().find(|c| !(0.0..=1.0).contains(*c)) {
        return Err(format!(
            "{name}: a confidence of {bad}, outside 0..1 (the chance of being within 50 mm)"
        ));
    }
    Ok(Some(
        d.chunks_exact(N)
            .map(|c| std::array::from_fn(|k| c[k]))
            .collect(),
    ))
}

impl Predictions {
    pub fn load(dir: &Path) -> Result<Self, String> {
        let markers = if dir.join(PRED_MARKERS).exists() {
            let (shape, d) = read_npy(dir, PRED_MARKERS)?;
            if shape.len() != 3 || shape[1] != MARKER_COUNT || shape[2] != 3 {
                return Err(format!(
                    "{PRED_MARKERS}: shape {shape:?}, expected [n, 53, 3]"
                ));
            }
            Some(rows::<MARKER_COUNT>(&d, PRED_MARKERS)?)
        } else {
            None
        };
        let joints = if dir.join(PRED_JOINTS).exists() {
            let (shape, d) = read_npy(dir, PRED_JOINTS)?;
            if shape.len() != 3 || shape[1] != JOINT_COUNT || shape[2] != 3 {
                return Err(format!(
                    "{PRED_JOINTS}: shape {shape:?}, expected [n, 19, 3]"
                ));
            }
            Some(rows::<JOINT_COUNT>(&d, PRED_JOINTS)?)
        } else {
            None
        };
        if markers.is_none() && joints.is_none() {
            return Err(format!(
                "{}: neither {PRED_MARKERS} nor {PRED_JOINTS}",
                dir.display()
            ));
        }
        let marker_confidence = load_confidence::<MARKER_COUNT>(dir, PRED_MARKER_CONFIDENCE)?;
        let joint_confidence = load_confidence::<JOINT_COUNT>(dir, PRED_JOINT_CONFIDENCE)?;
        let pred = Self {
            markers,
            joints,
            marker_confidence,
            joint_confidence,
        };
        pred.check_confidences()
            .map_err(|e| format!("{}: {e}", dir.display()))?;
        Ok(pred)
    }

    /// Each confidence file covers as many samples as the predictions it is of.
    pub fn check_confidences(&self) -> Result<(), String> {
        for (name, conf, of, what) in [
            (
                PRED_MARKER_CONFIDENCE,
                self.marker_confidence.as_ref().map(Vec::len),
                self.markers.as_ref().map(Vec::len),
                PRED_MARKERS,
            ),
            (
                PRED_JOINT_CONFIDENCE,
                self.joint_confidence.as_ref().map(Vec::len),
                self.joints.as_ref().map(Vec::len),
                PRED_JOINTS,
            ),
        ] {
            if let Some(c) = conf
                && of != Some(c)
            {
                return Err(format!(
                    "{name} covers {c} samples but {what} {}",
                    of.map_or("is absent".into(), |n| format!("covers {n}"))
                ));
            }
        }
        Ok(())
    }

    /// Writes the predictions in the format [`Self::load`] reads.
    pub fn save(&self, dir: &Path) -> Result<(), String> {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let write = |name: &str, shape: &[usize], data: Vec<f32>| -> Result<(), String> {
            let bytes = npy::encode_f32(shape, &data)?;
            std::fs::write(dir.join(name), bytes)
                .map_err(|e| format!("{}: {e}", dir.join(name).display()))
        };
        if let Some(m) = &self.markers {
            write(
                PRED_MARKERS,
                &[m.len(), MARKER_COUNT, 3],
                m.iter().flatten().flat_map(|v| v.to_array()).collect(),
            )?;
        }
        if let Some(j) = &self.joints {
            write(
                PRED_JOINTS,
                &[j.len(), JOINT_COUNT, 3],
                j.iter().flatten().flat_map(|v| v.to_array()).collect(),
            )?;
        }
        if let Some(c) = &self.marker_confidence {
            write(
                PRED_MARKER_CONFIDENCE,
                &[c.len(), MARKER_COUNT],
                c.iter().flatten().copied().collect(),
            )?;
        }
        if let Some(c) = &self.joint_confidence {
            write(
                PRED_JOINT_CONFIDENCE,
                &[c.len(), JOINT_COUNT],
                c.iter().flatten().copied().collect(),
            )?;
        }
        Ok(())
    }
}

/// One row of the per-joint table.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct JointRow {
    pub joint: String,
    pub mean_mm: f64,
    pub pck50: f64,
    pub mean_angle_deg: Option<f64>,
}

/// One row of the per-action table.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ActionRow {
    pub action: String,
    pub samples: usize,
    pub mpjpe_mm: Option<f64>,
    pub mpmpe_mm: Option<f64>,
    pub pck50_joints: Option<f64>,
}

/// The regions of [`Report::per_region`]: the true hips' horizontal distance from the volume
/// centre (the world origin), band edges in mm. The rig's cameras stand about 2 m out.
pub const REGION_EDGES_MM: [f32; 4] = [500.0, 750.0, 1000.0, 1250.0];

/// One row of the per-region table: the samples whose true hips are `from_mm` to `to_mm`
/// (horizontally) from the volume centre.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RegionRow {
    pub from_mm: f32,
    /// `None`: no upper edge.
    pub to_mm: Option<f32>,
    pub samples: usize,
    /// Of the split's samples.
    pub share: f64,
    /// Mean markers per sample that some camera saw, and that two or more saw.
    pub markers_seen: f64,
    pub markers_seen_by_two: f64,
    pub mpjpe_mm: Option<f64>,
    pub mpmpe_mm: Option<f64>,
    pub pck50_joints: Option<f64>,
    /// This region's part of the split's summed joint error.
    pub joint_error_share: Option<f64>,
    /// The mean of the predictions' joint confidences here (the box's own estimate of the
    /// share within 50 mm, beside `pck50_joints`), where the predictions carry them.
    pub mean_joint_confidence: Option<f64>,
}

/// The distance within which a confidence promises a joint or marker, mm (PCK3D@50's
/// threshold; `democap_core::refine`'s tables are counted with it too).
pub const CONFIDENCE_RADIUS_MM: f32 = 50.0;

/// The upper edges of [`Calibration::rows`] but the last (which ends at 1).
pub const CONFIDENCE_EDGES: [f64; 9] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9];

/// The keypoints whose confidence is `from` to `to`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConfidenceRow {
    pub from: f64,
    pub to: f64,
    pub keypoints: usize,
    /// Of the keypoints scored.
    pub share: f64,
    pub mean_confidence: f64,
    /// The share of them within 50 mm of the truth (what the confidence promises).
    pub within_50mm: f64,
    pub mean_error_mm: f64,
}

/// How well a confidence (the chance of being within 50 mm) matches what happened.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Calibration {
    /// Keypoints with a finite prediction and a finite truth.
    pub keypoints: usize,
    pub mean_confidence: f64,
    pub within_50mm: f64,
    /// The rows' `|mean_confidence - within_50mm|`, weighed by their shares (0: calibrated).
    pub calibration_error: f64,
    /// Mean of `(confidence - [within 50 mm])^2`.
    pub brier: f64,
    /// The same for one constant confidence at the split's own share within 50 mm, the best
    /// a confidence that says nothing about each keypoint can do.
    pub brier_constant: f64,
    /// `1 - brier / brier_constant`: above 0, the confidence tells keypoints apart.
    pub brier_skill: f64,
    /// Per sample: the correlation of its mean confidence with its share within 50 mm.
    pub sample_correlation: f64,
    pub rows: Vec<ConfidenceRow>,
}

/// The calibration of per-sample (confidence, error in mm) pairs; `None` without any.
pub fn calibration(samples: &[Vec<(f32, f32)>]) -> Option<Calibration> {
    let bins = CONFIDENCE_EDGES.len() + 1;
    // Per row: count, summed confidence, hits, summed error.
    let mut rows = vec![(0usize, 0.0f64, 0usize, 0.0f64); bins];
    let mut brier = 0.0f64;
    // Per sample: mean confidence and share within 50 mm.
    let mut per_sample = Vec::new();
    for s in samples {
        if s.is_empty() {
            continue;
        }
        let (mut c_sum, mut h) = (0.0f64, 0usize);
        for &(c, e) in s {
            let c = f64::from(c);
            let hit = e < CONFIDENCE_RADIUS_MM;
            let row = CONFIDENCE_EDGES.iter().take_while(|t| c >= **t).count();
            let r = &mut rows[row];
            r.0 += 1;
            r.1 += c;
            r.2 += usize::from(hit);
            r.3 += f64::from(e);
            brier += (c - f64::from(u8::from(hit))).powi(2);
            c_sum += c;
            h += usize::from(hit);
        }
        per_sample.push((c_sum / s.len() as f64, h as f64 / s.len() as f64));
    }
    let (n, conf_sum, hits) = rows
        .iter()
        .fold((0, 0.0, 0), |(n, c, h), r| (n + r.0, c + r.1, h + r.2));
    if n == 0 {
        return None;
    }
    let within = hits as f64 / n as f64;
    let brier = brier / n as f64;
    let brier_constant = within * (1.0 - within);
    let rows: Vec<ConfidenceRow> = rows
        .iter()
        .enumerate()
        .filter(|(_, r)| r.0 > 0)
        .map(|(k, r)| ConfidenceRow {
            from: if k == 0 { 0.0 } else { CONFIDENCE_EDGES[k - 1] },
            to: CONFIDENCE_EDGES.get(k).copied().unwrap_or(1.0),
            keypoints: r.0,
            share: r.0 as f64 / n as f64,
            mean_confidence: r.1 / r.0 as f64,
            within_50mm: r.2 as f64 / r.0 as f64,
            mean_error_mm: r.3 / r.0 as f64,
        })
        .collect();
    let m = per_sample.len() as f64;
    let (mc, mh) = per_sample
        .iter()
        .fold((0.0, 0.0), |(a, b), (c, h)| (a + c / m, b + h / m));
    let (mut cov, mut vc, mut vh) = (0.0, 0.0, 0.0);
    for (c, h) in &per_sample {
        cov += (c - mc) * (h - mh);
        vc += (c - mc) * (c - mc);
        vh += (h - mh) * (h - mh);
    }
    Some(Calibration {
        keypoints: n,
        mean_confidence: conf_sum / n as f64,
        within_50mm: within,
        calibration_error: rows
            .iter()
            .map(|r| r.share * (r.mean_confidence - r.within_50mm).abs())
            .sum(),
        brier,
        brier_constant,
        brier_skill: if brier_constant > 0.0 {
            1.0 - brier / brier_constant
        } else {
            f64::NAN
        },
        sample_correlation: if vc > 1e-12 && vh > 1e-12 {
            cov / (vc * vh).sqrt()
        } else {
            f64::NAN
        },
        rows,
    })
}

/// The whole evaluation of one prediction set on one split.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Report {
    pub name: String,
    pub split: String,
    pub samples: usize,
    pub joints: Option<PositionMetrics>,
    pub markers: Option<PositionMetrics>,
    pub angles: Option<AngleMetrics>,
    pub per_joint: Vec<JointRow>,
    pub per_action: Vec<ActionRow>,
    /// By the hips' distance from the volume centre ([`REGION_EDGES_MM`]); regions with no
    /// sample are left out.
    pub per_region: Vec<RegionRow>,
    /// How well the predictions' confidences say which joints (the 17 scored) and markers
    /// are within 50 mm, where the predictions carry them.
    pub joint_confidence: Option<Calibration>,
    pub marker_confidence: Option<Calibration>,
}

/// The [`REGION_EDGES_MM`] band of a true hips position.
fn region_of(hips: Vec3) -> usize {
    let r = Vec3::new(hips.x, 0.0, hips.z).length();
    REGION_EDGES_MM.iter().take_while(|e| r >= **e).count()
}

/// Per region: sample count, markers seen (summed), per-frame joint and marker errors.
#[derive(Clone, Default)]
struct RegionFrames {
    samples: usize,
    seen: usize,
    seen_by_two: usize,
    joints: Vec<Vec<Option<f32>>>,
    markers: Vec<Vec<Option<f32>>>,
    /// Summed joint confidences and how many.
    confidence: (f64, usize),
}

/// Per action: sample count, per-frame joint errors, per-frame marker errors.
type ActionFrames = (usize, Vec<Vec<Option<f32>>>, Vec<Vec<Option<f32>>>);

fn err(t: Vec3, p: Vec3) -> Option<Option<f32>> {
    if !t.is_finite() {
        None
    } else if !p.is_finite() {
        Some(None)
    } else {
        Some(Some(t.distance(p)))
    }
}

/// Scores `pred` against `truth`.
pub fn evaluate(name: &str, truth: &DatasetTruth, pred: &Predictions) -> Result<Report, String> {
    let n = truth.len();
    for (what, len) in [
        ("markers", pred.markers.as_ref().map(Vec::len)),
        ("joints", pred.joints.as_ref().map(Vec::len)),
    ] {
        if let Some(len) = len
            && len != n
        {
            return Err(format!(
                "predicted {what} cover {len} samples, the {} split has {n} \
                 (predictions of every Nth sample are scored with --every N)",
                truth.split
            ));
        }
    }
    let mut joint_frames = Vec::new();
    let mut marker_frames = Vec::new();
    let mut angle_frames = Vec::new();
    let mut per_joint_err = vec![Vec::new(); JOINT_COUNT];
    let mut per_joint_angle = vec![Vec::new(); JOINT_COUNT];
    let mut by_action: BTreeMap<String, ActionFrames> = BTreeMap::new();
    // Per region: samples, markers seen (any, two or more), joint and marker frames.
    let mut by_region: Vec<RegionFrames> = vec![Default::default(); REGION_EDGES_MM.len() + 1];
    // Per sample: (confidence, error) of each scored joint and marker.
    let mut joint_confidence = Vec::new();
    let mut marker_confidence = Vec::new();
    pred.check_confidences()?;
    for i in 0..n {
        let region = &mut by_region[region_of(truth.joints[i][joint::HIPS])];
        region.samples += 1;
        if let Some(seen) = truth.marker_seen_by.get(i) {
            region.seen += seen.iter().filter(|s| **s != 0).count();
            region.seen_by_two += seen.iter().filter(|s| s.count_ones() >= 2).count();
        }
        let entry = by_action.entry(truth.action[i].clone()).or_default();
        entry.0 += 1;
        if let Some(pj) = &pred.joints {
            let f: Vec<Option<f32>> = EVAL_JOINTS
                .iter()
                .filter_map(|j| err(truth.joints[i][*j], pj[i][*j]))
                .collect();
            for j in EVAL_JOINTS {
                if let Some(e) = err(truth.joints[i][j], pj[i][j]) {
                    per_joint_err[j].push(e);
                }
            }
            if let Some(pc) = &pred.joint_confidence {
                let pairs: Vec<(f32, f32)> = EVAL_JOINTS
                    .iter()
                    .filter_map(|j| match err(truth.joints[i][*j], pj[i][*j]) {
                        Some(Some(e)) => Some((pc[i][*j], e)),
                        _ => None,
                    })
                    .collect();
                region.confidence.0 += pairs.iter().map(|(c, _)| f64::from(*c)).sum::<f64>();
                region.confidence.1 += pairs.len();
                joint_confidence.push(pairs);
            }
            entry.1.push(f.clone());
            region.joints.push(f.clone());
            joint_frames.push(f);
            if pj[i].iter().all(|p| p.is_finite()) {
                let q = skeleton_joint_orientations(&pj[i]);
                let a: Vec<f64> = EVAL_JOINTS
                    .iter()
                    .map(|j| angle_deg(truth.orientations[i][*j], q[*j]))
                    .collect();
                for (j, v) in EVAL_JOINTS.iter().zip(&a) {
                    per_joint_angle[*j].push(*v);
                }
                angle_frames.push(a);
            }
        }
        if let Some(pm) = &pred.markers {
            let f: Vec<Option<f32>> = (0..MARKER_COUNT)
                .filter_map(|k| err(truth.markers[i][k], pm[i][k]))
                .collect();
            if let Some(pc) = &pred.marker_confidence {
                marker_confidence.push(
                    (0..MARKER_COUNT)
                        .filter_map(|k| match err(truth.markers[i][k], pm[i][k]) {
                            Some(Some(e)) => Some((pc[i][k], e)),
                            _ => None,
                        })
                        .collect(),
                );
            }
            entry.2.push(f.clone());
            region.markers.push(f.clone());
            marker_frames.push(f);
        }
    }
    let joints = pred
        .joints
        .as_ref()
        .map(|_| position_metrics(&joint_frames));
    let markers = pred
        .markers
        .as_ref()
        .map(|_| position_metrics(&marker_frames));
    let angles = pred.joints.as_ref().map(|_| angle_metrics(&angle_frames));
    let per_joint = if pred.joints.is_some() {
        EVAL_JOINTS
            .iter()
            .map(|j| {
                let m = position_metrics(&[per_joint_err[*j].clone()]);
                JointRow {
                    joint: JOINT_NAMES[*j].to_string(),
                    mean_mm: m.mean_mm,
                    pck50: m.pck50,
                    mean_angle_deg: (!per_joint_angle[*j].is_empty()).then(|| {
                        per_joint_angle[*j].iter().sum::<f64>() / per_joint_angle[*j].len() as f64
                    }),
                }
            })
            .collect()
    } else {
        Vec::new()
    };
    let per_action = by_action
        .into_iter()
        .map(|(action, (samples, jf, mf))| {
            let j = (!jf.is_empty()).then(|| position_metrics(&jf));
            let m = (!mf.is_empty()).then(|| position_metrics(&mf));
            ActionRow {
                action,
                samples,
                mpjpe_mm: j.as_ref().map(|j| j.mean_mm),
                mpmpe_mm: m.map(|m| m.mean_mm),
                pck50_joints: j.map(|j| j.pck50),
            }
        })
        .collect();
    let summed = |frames: &[Vec<Option<f32>>]| -> f64 {
        frames
            .iter()
            .flatten()
            .flatten()
            .map(|e| f64::from(*e))
            .sum()
    };
    let total_joint_error = summed(&joint_frames);
    let per_region = by_region
        .into_iter()
        .enumerate()
        .filter(|(_, r)| r.samples > 0)
        .map(|(k, r)| {
            let j = (!r.joints.is_empty()).then(|| position_metrics(&r.joints));
            let m = (!r.markers.is_empty()).then(|| position_metrics(&r.markers));
            RegionRow {
                from_mm: if k == 0 { 0.0 } else { REGION_EDGES_MM[k - 1] },
                to_mm: REGION_EDGES_MM.get(k).copied(),
                samples: r.samples,
                share: r.samples as f64 / n.max(1) as f64,
                markers_seen: r.seen as f64 / r.samples as f64,
                markers_seen_by_two: r.seen_by_two as f64 / r.samples as f64,
                mpjpe_mm: j.as_ref().map(|j| j.mean_mm),
                mpmpe_mm: m.map(|m| m.mean_mm),
                pck50_joints: j.map(|j| j.pck50),
                joint_error_share: (!r.joints.is_empty() && total_joint_error > 0.0)
                    .then(|| summed(&r.joints) / total_joint_error),
                mean_joint_confidence: (r.confidence.1 > 0)
                    .then(|| r.confidence.0 / r.confidence.1 as f64),
            }
        })
        .collect();
    Ok(Report {
        name: name.to_string(),
        split: truth.split.clone(),
        samples: n,
        joints,
        markers,
        angles,
        per_joint,
        per_action,
        per_region,
        joint_confidence: calibration(&joint_confidence),
        marker_confidence: calibration(&marker_confidence),
    })
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.filter(|v| v.is_finite())
        .map_or("-".into(), |v| format!("{v:.digits$}"))
}

/// The headline row values of a report: MPJPE, RMS-PJPE, MPMPE, RMS-PMPE, PCK3D@50 (joints),
/// PCK3D@50 (markers), MPJAE, RMS-PJAE.
fn headline(r: &Report) -> [String; 8] {
    [
        opt(r.joints.as_ref().map(|m| m.mean_mm), 2),
        opt(r.joints.as_ref().map(|m| m.rms_mm), 2),
        opt(r.markers.as_ref().map(|m| m.mean_mm), 2),
        opt(r.markers.as_ref().map(|m| m.rms_mm), 2),
        opt(r.joints.as_ref().map(|m| 100.0 * m.pck50), 2),
        opt(r.markers.as_ref().map(|m| 100.0 * m.pck50), 2),
        opt(r.angles.as_ref().map(|m| m.mean_deg), 2),
        opt(r.angles.as_ref().map(|m| m.rms_deg), 2),
    ]
}

const HEADLINE: &str = "| MPJPE | RMS-PJPE | MPMPE | RMS-PMPE | PCK3D@50 joints (%) | PCK3D@50 markers (%) | MPJAE | RMS-PJAE |";

/// A report as markdown: headline, PCK curve area, per-joint and per-action tables.
pub fn report_markdown(r: &Report) -> String {
    let mut s = format!(
        "## {} on {} ({} samples)\n\n{HEADLINE}\n|---|---|---|---|---|---|---|---|\n| {} |\n",
        r.name,
        r.split,
        r.samples,
        headline(r).join(" | ")
    );
    if let Some(j) = &r.joints {
        s += &format!(
            "\nJoints: PCK curve 0-150 mm area {:.3}, {} missing predictions of {}.\n",
            j.pck_auc, j.missing, j.keypoints
        );
    }
    if let Some(m) = &r.markers {
        s += &format!(
            "Markers: PCK curve 0-150 mm area {:.3}, {} missing predictions of {}.\n",
            m.pck_auc, m.missing, m.keypoints
        );
    }
    if !r.per_joint.is_empty() {
        s += "\n| joint | MPJPE (mm) | PCK3D@50 (%) | MPJAE (deg) |\n|---|---:|---:|---:|\n";
        for j in &r.per_joint {
            s += &format!(
                "| {} | {} | {} | {} |\n",
                j.joint,
                opt(Some(j.mean_mm), 1),
                opt(Some(100.0 * j.pck50), 1),
                opt(j.mean_angle_deg, 1)
            );
        }
    }
    s += "\n| action | samples | MPJPE (mm) | MPMPE (mm) | PCK3D@50 joints (%) |\n|---|---:|---:|---:|---:|\n";
    for a in &r.per_action {
        s += &format!(
            "| {} | {} | {} | {} | {} |\n",
            a.action,
            a.samples,
            opt(a.mpjpe_mm, 1),
            opt(a.mpmpe_mm, 1),
            opt(a.pck50_joints.map(|p| 100.0 * p), 1)
        );
    }
    if !r.per_region.is_empty() {
        s += "\n| hips from the volume centre (mm) | samples | share (%) | markers seen (any camera / two or more) | MPJPE (mm) | MPMPE (mm) | PCK3D@50 joints (%) | mean joint confidence (%) | share of the joint error (%) |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|\n";
        for g in &r.per_region {
            let band = match g.to_mm {
                Some(to) => format!("{:.0}-{to:.0}", g.from_mm),
                None => format!("{:.0} or more", g.from_mm),
            };
            s += &format!(
                "| {band} | {} | {} | {:.1} / {:.1} | {} | {} | {} | {} | {} |\n",
                g.samples,
                opt(Some(100.0 * g.share), 1),
                g.markers_seen,
                g.markers_seen_by_two,
                opt(g.mpjpe_mm, 1),
                opt(g.mpmpe_mm, 1),
                opt(g.pck50_joints.map(|p| 100.0 * p), 1),
                opt(g.mean_joint_confidence.map(|p| 100.0 * p), 1),
                opt(g.joint_error_share.map(|p| 100.0 * p), 1)
            );
        }
    }
    for (what, c) in [
        ("joints", &r.joint_confidence),
        ("markers", &r.marker_confidence),
    ] {
        if let Some(c) = c {
            s += &calibration_markdown(what, c);
        }
    }
    s
}

/// A [`Calibration`] as markdown: its summary line and its rows.
pub fn calibration_markdown(what: &str, c: &Calibration) -> String {
    let mut s = format!(
        "\nConfidence of the {what} ({} scored): mean {:.1} %, within 50 mm {:.1} %; calibration error {:.1} points; Brier {:.4} against {:.4} for a constant (skill {:.3}); per sample, correlation with the share within 50 mm {:.3}.\n\n| confidence (%) | {what} | share (%) | mean confidence (%) | within 50 mm (%) | mean error (mm) |\n|---|---:|---:|---:|---:|---:|\n",
        c.keypoints,
        100.0 * c.mean_confidence,
        100.0 * c.within_50mm,
        100.0 * c.calibration_error,
        c.brier,
        c.brier_constant,
        c.brier_skill,
        c.sample_correlation
    );
    for row in &c.rows {
        s += &format!(
            "| {:.0}-{:.0} | {} | {:.1} | {:.1} | {:.1} | {:.1} |\n",
            100.0 * row.from,
            100.0 * row.to,
            row.keypoints,
            100.0 * row.share,
            100.0 * row.mean_confidence,
            100.0 * row.within_50mm,
            row.mean_error_mm
        );
    }
    s
}

/// Several reports side by side (headline metrics, one row per report).
pub fn compare_markdown(reports: &[Report]) -> String {
    let mut s = format!(
        "| result | split | samples {HEADLINE}\n|---|---|---|---|---|---|---|---|---|---|---|\n"
    );
    for r in reports {
        s += &format!(
            "| {} | {} | {} | {} |\n",
            r.name,
            r.split,
            r.samples,
            headline(r).join(" | ")
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use democap_sim::placement::joint_orientations;

    #[test]
    fn known_errors_give_known_metrics() {
        // Frame 1: errors 10 and 30 -> rms sqrt(500); frame 2: 60 and a missing prediction.
        let frames = vec![vec![Some(10.0), Some(30.0)], vec![Some(60.0), None]];
        let m = position_metrics(&frames);
        assert!((m.mean_mm - 100.0 / 3.0).abs() < 1e-9);
        assert!((m.rms_mm - (500f64.sqrt() + 60.0) / 2.0).abs() < 1e-9);
        assert!((m.pck50 - 0.5).abs() < 1e-12); // 10 and 30 of four keypoints
        assert_eq!(m.missing, 1);
        assert_eq!(m.keypoints, 4);
        // Curve: 0 below 0 mm, 0.25 from 15 mm, 0.5 from 35 mm, 0.75 from 65 mm.
        let at = |t: f32| m.pck_curve.iter().find(|c| c.0 == t).map(|c| c.1);
        assert_eq!(at(10.0), Some(0.0));
        assert_eq!(at(15.0), Some(0.25));
        assert_eq!(at(35.0), Some(0.5));
        assert_eq!(at(150.0), Some(0.75));
        // Area by hand: trapezoids of the step curve on the 5 mm grid.
        let mut area = 0.0;
        for w in m.pck_curve.windows(2) {
            area += 0.5 * (w[0].1 + w[1].1) * 5.0;
        }
        assert!((m.pck_auc - area / 150.0).abs() < 1e-12);
    }

    #[test]
    fn angles_between_quaternions() {
        let a = Quat::IDENTITY;
        let b = Quat::from_rotation_y(30f32.to_radians());
        assert!((angle_deg(a, b) - 30.0).abs() < 1e-3);
        // q and -q are the same orientation (to the float precision of a unit quaternion).
        assert!(angle_deg(b, -b) < 0.1, "{}", angle_deg(b, -b));
        let m = angle_metrics(&[vec![30.0, 0.0], vec![10.0]]);
        assert!((m.mean_deg - 40.0 / 3.0).abs() < 1e-9);
        assert!((m.rms_deg - ((450.0f64).sqrt() + 10.0) / 2.0).abs() < 1e-9);
    }

    fn truth_of(joints: [Vec3; JOINT_COUNT], markers: [Vec3; MARKER_COUNT]) -> DatasetTruth {
        let q = joint_orientations(&joints, &markers);
        DatasetTruth {
            split: "unit".into(),
            markers: vec![markers; 2],
            joints: vec![joints; 2],
            orientations: vec![q; 2],
            action: vec!["walk".into(), "kick".into()],
            clouds: vec![Vec::new(); 2],
            cloud_camera_masks: vec![Vec::new(); 2],
            clip: vec![0, 0],
            sample_index: vec![0, 1],
            marker_seen_by: vec![[0; MARKER_COUNT]; 2],
            fps: 30.0,
        }
    }

    /// The first pose of the simulator's procedural walk: its joints and markers.
    fn walking_body() -> ([Vec3; JOINT_COUNT], [Vec3; MARKER_COUNT]) {
        let mut pose = democap_sim::body::BodyPose::default();
        democap_sim::motion::MotionSource::sample(
            &democap_sim::ProceduralWalk::new(1),
            0,
            &mut pose,
        );
        let mut joints = [Vec3::ZERO; JOINT_COUNT];
        joints.copy_from_slice(pose.joints());
        let mut ms = [democap_sim::body::MarkerState::default(); MARKER_COUNT];
        democap_sim::body::markers(&pose, &mut ms);
        (joints, ms.map(|m| m.position_mm))
    }

    #[test]
    fn a_known_offset_gives_known_metrics_and_zero_angles() {
        let (joints, markers) = walking_body();
        let truth = truth_of(joints, markers);
        // Everything shifted by (30, 40, 0): every error is 50 mm, orientations unchanged.
        let shift = Vec3::new(30.0, 40.0, 0.0);
        let pred = Predictions {
            markers: Some(vec![markers.map(|m| m + shift); 2]),
            joints: Some(vec![joints.map(|j| j + shift); 2]),
            ..Predictions::default()
        };
        let r = evaluate("shift", &truth, &pred).unwrap();
        let j = r.joints.as_ref().unwrap();
        assert!((j.mean_mm - 50.0).abs() < 1e-3);
        assert!((j.rms_mm - 50.0).abs() < 1e-3);
        assert_eq!(j.keypoints, 2 * 17);
        assert!(j.pck50 < 0.5, "50 mm is not below 50 mm");
        let m = r.markers.as_ref().unwrap();
        assert!((m.mean_mm - 50.0).abs() < 1e-3);
        assert!(r.angles.as_ref().unwrap().mean_deg < 0.1);
        assert_eq!(r.per_action.len(), 2);
        assert_eq!(r.per_joint.len(), 17);
        // A perfect prediction: zero error, full PCK.
        let perfect = Predictions {
            markers: Some(vec![markers; 2]),
            joints: Some(vec![joints; 2]),
            ..Predictions::default()
        };
        let r = evaluate("perfect", &truth, &perfect).unwrap();
        assert!(r.joints.as_ref().unwrap().mean_mm < 1e-6);
        assert!((r.joints.as_ref().unwrap().pck50 - 1.0).abs() < 1e-12);
        assert!(compare_markdown(std::slice::from_ref(&r)).contains("perfect"));
        assert!(report_markdown(&r).contains("| LeftFoot |"));
        // Wrong sample count is an error.
        let short = Predictions {
            markers: None,
            joints: Some(vec![joints; 1]),
            ..Predictions::default()
        };
        assert!(
            evaluate("short", &truth, &short)
                .unwrap_err()
                .contains("1 samples")
        );
    }

    #[test]
    fn the_region_table_splits_the_error_by_the_hips_distance_from_the_volume_centre() {
        let (joints, markers) = walking_body();
        // The body with its hips over the centre, and moved 1,100 mm out (x and z).
        let centred = |p: Vec3| p - Vec3::new(joints[0].x, 0.0, joints[0].z);
        let out = Vec3::new(660.0, 0.0, -880.0);
        let mut truth = truth_of(joints.map(centred), markers.map(centred));
        truth.joints[1] = truth.joints[0].map(|j| j + out);
        truth.markers[1] = truth.markers[0].map(|m| m + out);
        // Sample 0: every marker seen by two cameras; sample 1: 20 by one, 5 by two.
        truth.marker_seen_by[0] = [0b0011; MARKER_COUNT];
        truth.marker_seen_by[1] = std::array::from_fn(|k| match k {
            0..20 => 0b0100,
            20..25 => 0b1001,
            _ => 0,
        });
        // Errors of 10 mm at the centre and 100 mm out there.
        let (near, far) = (Vec3::new(10.0, 0.0, 0.0), Vec3::new(0.0, 60.0, 80.0));
        let pred = Predictions {
            markers: Some(vec![
                truth.markers[0].map(|m| m + near),
                truth.markers[1].map(|m| m + far),
            ]),
            joints: Some(vec![
                truth.joints[0].map(|j| j + near),
                truth.joints[1].map(|j| j + far),
            ]),
            ..Predictions::default()
        };
        let r = evaluate("regions", &truth, &pred).unwrap();
        assert_eq!(r.per_region.len(), 2, "{:?}", r.per_region);
        let (a, b) = (&r.per_region[0], &r.per_region[1]);
        assert_eq!((a.from_mm, a.to_mm, a.samples), (0.0, Some(500.0), 1));
        assert_eq!((b.from_mm, b.to_mm, b.samples), (1000.0, Some(1250.0), 1));
        assert!((a.mpjpe_mm.unwrap() - 10.0).abs() < 1e-3);
        assert!((b.mpjpe_mm.unwrap() - 100.0).abs() < 1e-3);
        assert!((b.mpmpe_mm.unwrap() - 100.0).abs() < 1e-3);
        assert_eq!((a.pck50_joints, b.pck50_joints), (Some(1.0), Some(0.0)));
        assert!((a.joint_error_share.unwrap() - 10.0 / 110.0).abs() < 1e-6);
        assert!((b.joint_error_share.unwrap() - 100.0 / 110.0).abs() < 1e-6);
        assert_eq!((a.markers_seen, a.markers_seen_by_two), (53.0, 53.0));
        assert_eq!((b.markers_seen, b.markers_seen_by_two), (25.0, 5.0));
        assert!((a.share - 0.5).abs() < 1e-12);
        let md = report_markdown(&r);
        assert!(
            md.contains("| 1000-1250 | 1 | 50.0 | 25.0 / 5.0 | 100.0 | 100.0 | 0.0 | - | 90.9 |"),
            "{md}"
        );
        // With the box's joint confidences: each region's mean beside its PCK.
        let pred = Predictions {
            joint_confidence: Some(vec![[0.9; JOINT_COUNT], [0.2; JOINT_COUNT]]),
            ..pred
        };
        let r = evaluate("regions", &truth, &pred).unwrap();
        let means: Vec<Option<f64>> = r
            .per_region
            .iter()
            .map(|g| g.mean_joint_confidence)
            .collect();
        assert!((means[0].unwrap() - 0.9).abs() < 1e-6 && (means[1].unwrap() - 0.2).abs() < 1e-6);
        assert!(report_markdown(&r).contains("| 0.0 | 20.0 | 90.9 |"));
        // Far out: the last band has no upper edge.
        truth.joints[1] = truth.joints[0].map(|j| j + 2.0 * out);
        let r = evaluate("regions", &truth, &pred).unwrap();
        assert_eq!(r.per_region[1].to_mm, None);
        assert!(report_markdown(&r).contains("| 1250 or more |"));
    }

    #[test]
    fn a_confidence_is_scored_against_how_often_it_comes_true() {
        // Sample A: three joints at 95 % within 50 mm (10, 20, 30 mm) and one at 15 % 80 mm
        // off; sample B: two at 15 %, 90 and 10 mm off.
        let samples = vec![
            vec![(0.95, 10.0), (0.95, 20.0), (0.95, 30.0), (0.15, 80.0)],
            vec![(0.15, 90.0), (0.15, 10.0)],
            Vec::new(),
        ];
        let c = calibration(&samples).unwrap();
        assert_eq!(c.keypoints, 6);
        assert!((c.within_50mm - 4.0 / 6.0).abs() < 1e-12);
        assert!((c.mean_confidence - (3.0 * 0.95 + 3.0 * 0.15) / 6.0).abs() < 1e-6);
        // Rows 10-20 % (within 1 of 3) and 90-100 % (3 of 3).
        assert_eq!(c.rows.len(), 2);
        assert_eq!(
            (c.rows[0].from, c.rows[0].to, c.rows[0].keypoints),
            (0.1, 0.2, 3)
        );
        assert_eq!(
            (c.rows[1].from, c.rows[1].to, c.rows[1].keypoints),
            (0.9, 1.0, 3)
        );
        assert!((c.rows[0].within_50mm - 1.0 / 3.0).abs() < 1e-12);
        assert!((c.rows[1].mean_error_mm - 20.0).abs() < 1e-9);
        assert!((c.calibration_error - (0.5 * 0.05 + 0.5 * (1.0 / 3.0 - 0.15))).abs() < 1e-6);
        // Brier: 3 x 0.05^2 + 0.15^2 + 0.15^2 + 0.85^2 over 6, against 2/3 x 1/3.
        assert!((c.brier - 0.775 / 6.0).abs() < 1e-6);
        assert!((c.brier_constant - 2.0 / 9.0).abs() < 1e-12);
        assert!((c.brier_skill - (1.0 - 0.775 / 6.0 * 4.5)).abs() < 1e-5);
        // Per sample: A (75 %, 3 of 4 within), B (15 %, 1 of 2): they rise together.
        assert!((c.sample_correlation - 1.0).abs() < 1e-9);
        let md = calibration_markdown("joints", &c);
        assert!(
            md.contains("| 90-100 | 3 | 50.0 | 95.0 | 100.0 | 20.0 |"),
            "{md}"
        );
        // One constant confidence says nothing about which sample is better.
        let flat = calibration(&[vec![(0.5, 10.0)], vec![(0.5, 90.0)]]).unwrap();
        assert!(flat.sample_correlation.is_nan() && flat.brier_skill.abs() < 1e-12);
        assert!(calibration(&[Vec::new()]).is_none());
    }

    #[test]
    fn confidence_files_that_cannot_be_chances_are_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("democap-confidence-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let pred = Predictions {
            joints: Some(vec![[Vec3::ZERO; JOINT_COUNT]; 2]),
            joint_confidence: Some(vec![[0.25; JOINT_COUNT], [1.0; JOINT_COUNT]]),
            ..Predictions::default()
        };
        pred.save(&dir).unwrap();
        let back = Predictions::load(&dir).unwrap();
        assert_eq!(back.joint_confidence, pred.joint_confidence);
        assert_eq!(back.marker_confidence, None);
        let put = |shape: &[usize], data: &[f32]| {
            std::fs::write(
                dir.join(PRED_JOINT_CONFIDENCE),
                npy::encode_f32(shape, data).unwrap(),
            )
            .unwrap();
            Predictions::load(&dir).unwrap_err()
        };
        let e = put(&[2, JOINT_COUNT], &[1.5; 2 * JOINT_COUNT]);
        assert!(
            e.contains(PRED_JOINT_CONFIDENCE) && e.contains("outside 0..1"),
            "{e}"
        );
        let e = put(&[2, 3], &[0.5; 6]);
        assert!(e.contains("expected [n, 19]"), "{e}");
        let e = put(&[3, JOINT_COUNT], &[0.5; 3 * JOINT_COUNT]);
        assert!(
            e.contains("covers 3 samples") && e.contains("covers 2"),
            "{e}"
        );
        // Marker confidences without markers.
        std::fs::remove_file(dir.join(PRED_JOINT_CONFIDENCE)).unwrap();
        std::fs::write(
            dir.join(PRED_MARKER_CONFIDENCE),
            npy::encode_f32(&[2, MARKER_COUNT], &[0.5; 2 * MARKER_COUNT]).unwrap(),
        )
        .unwrap();
        let e = Predictions::load(&dir).unwrap_err();
        assert!(
            e.contains(PRED_MARKER_CONFIDENCE) && e.contains("absent"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn every_nth_sample_keeps_the_rows_together() {
        let mut truth = truth_of([Vec3::ZERO; JOINT_COUNT], [Vec3::ZERO; MARKER_COUNT]);
        // Five samples, each tagged by its index in its first joint and its action.
        let base = truth.clone();
        truth.joints = (0..5)
            .map(|i| {
                let mut j = base.joints[0];
                j[0] = Vec3::splat(i as f32);
                j
            })
            .collect();
        truth.markers = vec![base.markers[0]; 5];
        truth.orientations = vec![base.orientations[0]; 5];
        truth.action = (0..5).map(|i| format!("a{i}")).collect();
        truth.clouds = vec![Vec::new(); 5];
        truth.marker_seen_by = (0..5).map(|i| [i as u8; MARKER_COUNT]).collect();
        let sub = truth.clone().every(2).unwrap();
        assert_eq!(sub.len(), 3);
        assert_eq!(sub.split, "unit/2");
        assert_eq!(
            sub.joints.iter().map(|j| j[0].x).collect::<Vec<_>>(),
            vec![0.0, 2.0, 4.0]
        );
        assert_eq!(sub.action, vec!["a0", "a2", "a4"]);
        assert_eq!(
            sub.marker_seen_by.iter().map(|s| s[0]).collect::<Vec<_>>(),
            vec![0, 2, 4]
        );
        assert_eq!(sub.orientations.len(), 3);
        assert_eq!(truth.clone().every(1).unwrap().len(), 5);
        assert!(truth.every(0).unwrap_err().contains("at least 1"));
    }
}
