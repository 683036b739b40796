//! Bump detection during capture. For every pair of cameras, markers both saw (matched by
//! 3D proximity) give two rays from the calibration; while the calibration holds, the rays
//! of a true match (nearly) intersect: their closest distance rests on the precise 2D
//! centroids, not on the noisy depth. Matching by proximity also pairs different markers
//! (depth noise exceeds marker spacing), so the statistic is the 10th percentile of the ray
//! distances over a sliding window: the true matches. Its value right after start-up is the
//! baseline; a pair whose percentile grows past 3 x baseline + 0.5 mm disagrees, and a camera
//! all of whose pairs disagree while another pair still agrees has moved.

use std::collections::VecDeque;

use democap_core::detect::Observation;
use democap_core::frame::CameraModel;
use glam::Vec3;

/// Ray distances kept per camera pair.
pub const WINDOW_PAIRS: usize = 150;
/// Pairs needed before a camera pair is judged.
pub const MIN_PAIRS: usize = 60;
/// Frames after start-up that set the baseline (2 s at 30 Hz).
pub const BASELINE_FRAMES: usize = 60;
/// A pair disagrees when its percentile exceeds this factor of its baseline ...
pub const GROWTH_FACTOR: f32 = 3.0;
/// ... plus this margin, mm.
pub const GROWTH_MARGIN_MM: f32 = 0.5;
/// Observations of two cameras closer than this may be the same marker, mm.
const MATCH_GATE_MM: f32 = 150.0;

/// Watches the cameras' agreement.
#[derive(Clone, Debug)]
pub struct BumpMonitor {
    cameras: Vec<CameraModel>,
    pairs: Vec<VecDeque<f32>>,
    frames: usize,
    baseline: Vec<Option<f32>>,
}

/// How one camera agrees with the others.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Agreement {
    pub camera_id: u8,
    /// The largest 10th-percentile ray distance over its pairs, mm.
    pub worst_pair_mm: f32,
    /// Its pairs with a baseline.
    pub judged_pairs: usize,
    pub moved: bool,
}

fn pair_index(n: usize, a: usize, b: usize) -> usize {
    let (a, b) = if a < b { (a, b) } else { (b, a) };
    a * n + b
}

fn ray(camera: &CameraModel, o: &Observation) -> (Vec3, Vec3) {
    let d = camera
        .intrinsics()
        .deproject(o.centroid_px, 1.0)
        .normalize();
    (
        camera.position_world_mm(),
        camera.world_from_camera().transform_vector3(d),
    )
}

/// Closest distance between two lines.
fn line_distance((p, u): (Vec3, Vec3), (q, v): (Vec3, Vec3)) -> f32 {
    let n = u.cross(v);
    let len = n.length();
    if len < 1e-6 {
        return (q - p).cross(u).length();
    }
    ((q - p).dot(n) / len).abs()
}

fn low_percentile(v: &VecDeque<f32>) -> f32 {
    let mut s: Vec<f32> = v.iter().copied().collect();
    s.sort_unstable_by(f32::total_cmp);
    s[(s.len() - 1) / 10]
}

impl BumpMonitor {
    /// `cameras[slot]` is the calibration of camera id `slot`.
    pub fn new(cameras: Vec<CameraModel>) -> Self {
        let n = cameras.len();
        Self {
            cameras,
            pairs: vec![VecDeque::new(); n * n],
            frames: 0,
            baseline: vec![None; n * n],
        }
    }

    /// Adds one frame set's observations (world frame through the calibration).
    pub fn add(&mut self, observations: &[Observation]) {
        let n = self.cameras.len();
        for o in observations {
            let a = o.camera_id as usize;
            if a >= n {
                continue;
            }
            for b in (a + 1)..n {
                let nearest = observations
                    .iter()
                    .filter(|p| p.camera_id as usize == b)
                    .min_by(|x, y| {
                        x.position_world_mm
                            .distance_squared(o.position_world_mm)
                            .total_cmp(&y.position_world_mm.distance_squared(o.position_world_mm))
                    });
                let Some(p) = nearest else { continue };
                if p.position_world_mm.distance(o.position_world_mm) > MATCH_GATE_MM {
                    continue;
                }
                let d = line_distance(ray(&self.cameras[a], o), ray(&self.cameras[b], p));
                let w = &mut self.pairs[pair_index(n, a, b)];
                w.push_back(d);
                if w.len() > WINDOW_PAIRS {
                    w.pop_front();
                }
            }
        }
        self.frames += 1;
        if self.frames == BASELINE_FRAMES {
            for (b, w) in self.baseline.iter_mut().zip(&self.pairs) {
                *b = (w.len() >= MIN_PAIRS).then(|| low_percentile(w));
            }
        }
    }

    pub fn agreement(&self) -> Vec<Agreement> {
        let n = self.cameras.len();
        // (now, disagrees) of each pair with a baseline.
        let judge = |a: usize, b: usize| {
            let k = pair_index(n, a, b);
            let w = &self.pairs[k];
            let base = self.baseline[k]?;
            (w.len() >= MIN_PAIRS).then(|| {
                let now = low_percentile(w);
                (now, now > GROWTH_FACTOR * base + GROWTH_MARGIN_MM)
            })
        };
        (0..n)
            .map(|c| {
                let own: Vec<(f32, bool)> = (0..n)
                    .filter(|o| *o != c)
                    .filter_map(|o| judge(c, o))
                    .collect();
                let others_agree = (0..n).any(|a| {
                    ((a + 1)..n).any(|b| a != c && b != c && judge(a, b).is_some_and(|j| !j.1))
                });
                Agreement {
                    camera_id: self.cameras[c].id(),
                    worst_pair_mm: own.iter().map(|j| j.0).fold(0.0f32, f32::max),
                    judged_pairs: own.len(),
                    moved: !own.is_empty() && own.iter().all(|j| j.1) && others_agree,
                }
            })
            .collect()
    }

    /// "camera N moved: recalibrate" for each flagged camera.
    pub fn messages(&self) -> Vec<String> {
        self.agreement()
            .iter()
            .filter(|a| a.moved)
            .map(|a| {
                format!(
                    "camera {} moved: recalibrate (its rays no longer meet the other cameras')",
                    a.camera_id
                )
            })
            .collect()
    }
}
