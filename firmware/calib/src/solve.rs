//! From wand samples to camera poses: robust initial registration of each camera to a
//! reference camera (RANSAC + Horn/Kabsch on the depth-based 3D points), then a joint
//! refinement on the precise 2D IR centroids (alternating ray triangulation of the wand
//! markers, the wand's known length fixing the scale, and per-camera Gauss-Newton on the
//! reprojection error), then the world frame from the L-frame on the floor.

use democap_core::frame::Intrinsics;
use glam::{DAffine3, DMat3, DQuat, DVec2, DVec3};

use crate::CalibError;
use crate::math::{kabsch, triangulate};
use crate::objects::{Detection, Objects, WandSearch, WandView, find_wand};

/// Fewest wand views per camera before the result can be trusted.
pub const MIN_SAMPLES: usize = 60;
/// Views per camera after which waving can stop.
pub const ENOUGH_SAMPLES: usize = 150;
/// Fewest frames a camera must share with the cameras registered before it.
pub const MIN_COMMON_SAMPLES: usize = 20;
/// Largest acceptable RMS reprojection error, px.
pub const MAX_RESIDUAL_PX: f64 = 1.5;
/// Rounds of triangulation + per-camera refinement.
pub const REFINEMENT_ROUNDS: usize = 100;
/// Image cells (of 3 x 3) a camera must have seen the wand in.
pub const MIN_COVERED_CELLS: usize = 6;

/// A camera to calibrate.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraInfo {
    pub id: u8,
    pub serial: String,
    pub intrinsics: Intrinsics,
}

impl CameraInfo {
    fn ray(&self, pixel: DVec2) -> DVec3 {
        let k = &self.intrinsics;
        DVec3::new(
            (pixel.x - k.ppx as f64) / k.fx as f64,
            (pixel.y - k.ppy as f64) / k.fy as f64,
            1.0,
        )
        .normalize()
    }

    fn project(&self, p: DVec3) -> Option<DVec2> {
        let k = &self.intrinsics;
        (p.z > 1.0).then(|| {
            DVec2::new(
                p.x / p.z * k.fx as f64 + k.ppx as f64,
                p.y / p.z * k.fy as f64 + k.ppy as f64,
            )
        })
    }

    fn cell(&self, pixel: DVec2) -> usize {
        let w = self.intrinsics.size.width() as f64;
        let h = self.intrinsics.size.height() as f64;
        let cx = ((pixel.x / w * 3.0).floor() as i64).clamp(0, 2) as usize;
        let cy = ((pixel.y / h * 3.0).floor() as i64).clamp(0, 2) as usize;
        cy * 3 + cx
    }
}

/// Wand samples gathered frame by frame.
#[derive(Clone, Debug)]
pub struct Collector {
    pub cameras: Vec<CameraInfo>,
    pub objects: Objects,
    /// Per frame, per camera slot: the wand as that camera saw it.
    pub samples: Vec<Vec<Option<WandView>>>,
    pub frames: u64,
    /// Frames where some camera saw two wands (refused).
    pub several_wands: u64,
}

/// Progress of the wave, per camera.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraProgress {
    pub id: u8,
    pub samples: usize,
    pub covered_cells: usize,
    /// What to do next, in words, or `None` when this camera has enough.
    pub advice: Option<String>,
}

const CELL_NAMES: [&str; 9] = [
    "top-left",
    "top",
    "top-right",
    "left",
    "centre",
    "right",
    "bottom-left",
    "bottom",
    "bottom-right",
];

impl Collector {
    pub fn new(cameras: Vec<CameraInfo>, objects: Objects) -> Self {
        Self {
            cameras,
            objects,
            samples: Vec::new(),
            frames: 0,
            several_wands: 0,
        }
    }

    /// Adds one synchronized frame set: each camera's detections in its own frame.
    pub fn add_frame(&mut self, detections: &[Vec<Detection>]) {
        self.frames += 1;
        let mut views = vec![None; self.cameras.len()];
        for (slot, d) in detections.iter().enumerate().take(self.cameras.len()) {
            match find_wand(d, &self.objects.wand) {
                WandSearch::Found(v) => views[slot] = Some(v),
                WandSearch::Several => {
                    self.several_wands += 1;
                    return;
                }
                WandSearch::None => {}
            }
        }
        // A frame only helps when at least two cameras saw the wand.
        if views.iter().filter(|v| v.is_some()).count() >= 2 {
            self.samples.push(views);
        }
    }

    /// Samples, coverage and advice per camera.
    pub fn progress(&self) -> Vec<CameraProgress> {
        self.cameras
            .iter()
            .enumerate()
            .map(|(slot, cam)| {
                let mut cells = [0usize; 9];
                let mut depth = [0usize; 3];
                let mut n = 0;
                for s in &self.samples {
                    if let Some(v) = &s[slot] {
                        n += 1;
                        cells[cam.cell(v.markers[1].pixel)] += 1;
                        let z = v.markers[1].point_camera_mm.z;
                        depth[if z < 1500.0 {
                            0
                        } else if z < 2500.0 {
                            1
                        } else {
                            2
                        }] += 1;
                    }
                }
                let covered = cells.iter().filter(|c| **c >= 5).count();
                let advice = if n >= ENOUGH_SAMPLES && covered >= MIN_COVERED_CELLS {
                    None
                } else {
                    let (empty, _) = cells
                        .iter()
                        .enumerate()
                        .min_by_key(|(_, c)| **c)
                        .unwrap_or((4, &0));
                    let range = if depth[0] <= depth[2] {
                        "closer to it"
                    } else {
                        "farther from it"
                    };
                    let have = if n < ENOUGH_SAMPLES {
                        format!("{n} of {ENOUGH_SAMPLES} samples")
                    } else {
                        format!("{covered} of the {MIN_COVERED_CELLS} parts of its view it needs")
                    };
                    Some(format!(
                        "camera {}: {have}; wave in the {} of its view, {range}",
                        cam.id, CELL_NAMES[empty]
                    ))
                };
                CameraProgress {
                    id: cam.id,
                    samples: n,
                    covered_cells: covered,
                    advice,
                }
            })
            .collect()
    }

    /// Every camera has enough samples over enough of its view.
    pub fn enough(&self) -> bool {
        self.progress().iter().all(|p| p.advice.is_none())
    }
}

/// A solved camera.
#[derive(Clone, Debug, PartialEq)]
pub struct SolvedCamera {
    pub id: u8,
    pub serial: String,
    pub intrinsics: Intrinsics,
    pub world_from_camera: DAffine3,
    pub residual_px: f64,
    /// RMS distance of the triangulated markers from this camera's rays, mm.
    pub residual_mm: f64,
    pub samples: usize,
    pub covered_cells: usize,
}

impl SolvedCamera {
    /// "A" (<= 0.5 px), "B" (<= 1 px) or "C" (<= 1.5 px).
    pub fn grade(&self) -> &'static str {
        if self.residual_px <= 0.5 {
            "A"
        } else if self.residual_px <= 1.0 {
            "B"
        } else {
            "C"
        }
    }
}

/// The result of a calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    pub cameras: Vec<SolvedCamera>,
    pub reference_camera: u8,
    /// RMS error of the triangulated wand length, mm.
    pub wand_length_rms_mm: f64,
    pub samples: usize,
}

/// camera_from_ref of each camera during the solve.
type Poses = Vec<Option<(DQuat, DVec3)>>;

/// The wand markers of each sample, triangulated in the reference frame.
type SamplePoints = Vec<[Option<DVec3>; 3]>;

/// Reference camera slot, poses, triangulated wand points, wand length RMS error (mm).
type PoseSolve = (usize, Poses, SamplePoints, f64);

fn common(samples: &[Vec<Option<WandView>>], a: usize, b: usize) -> Vec<usize> {
    samples
        .iter()
        .enumerate()
        .filter(|(_, s)| s[a].is_some() && s[b].is_some())
        .map(|(i, _)| i)
        .collect()
}

/// RANSAC over frames: the rigid transform taking camera `c`'s points onto the reference
/// frame points `target` (per frame), with frames fitting within 80 mm as inliers.
fn register(c_points: &[[DVec3; 3]], target: &[[DVec3; 3]]) -> Option<(DQuat, DVec3)> {
    let n = c_points.len();
    let mut best: Option<(usize, (DQuat, DVec3))> = None;
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let mut next = |m: usize| {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed % m as u64) as usize
    };
    for _ in 0..200 {
        let (i, j, k) = (next(n), next(n), next(n));
        if i == j || j == k || i == k {
            continue;
        }
        let a: Vec<DVec3> = [i, j, k].iter().flat_map(|f| c_points[*f]).collect();
        let b: Vec<DVec3> = [i, j, k].iter().flat_map(|f| target[*f]).collect();
        let Some((q, t)) = kabsch(&a, &b) else {
            continue;
        };
        let inliers = (0..n)
            .filter(|f| (0..3).all(|m| (q * c_points[*f][m] + t).distance(target[*f][m]) < 80.0))
            .count();
        if best.as_ref().is_none_or(|(b, _)| inliers > *b) {
            best = Some((inliers, (q, t)));
        }
    }
    let (_, (q, t)) = best?;
    let inl: Vec<usize> = (0..n)
        .filter(|f| (0..3).all(|m| (q * c_points[*f][m] + t).distance(target[*f][m]) < 80.0))
        .collect();
    if inl.len() < 3 {
        return None;
    }
    let a: Vec<DVec3> = inl.iter().flat_map(|f| c_points[*f]).collect();
    let b: Vec<DVec3> = inl.iter().flat_map(|f| target[*f]).collect();
    kabsch(&a, &b)
}

fn small_rotation(w: DVec3) -> DQuat {
    let angle = w.length();
    if angle < 1e-15 {
        DQuat::IDENTITY
    } else {
        DQuat::from_axis_angle(w / angle, angle)
    }
}

/// Gauss-Newton on one camera's pose (camera_from_ref) against 3D points and pixels.
fn refine_camera(
    cam: &CameraInfo,
    pose: (DQuat, DVec3),
    points: &[(DVec3, DVec2)],
) -> (DQuat, DVec3) {
    let (mut q, mut t) = pose;
    let residuals = |q: DQuat, t: DVec3, out: &mut Vec<f64>| {
        out.clear();
        for (x, px) in points {
            match cam.project(q * *x + t) {
                Some(p) => {
                    let r = p - *px;
                    // Huber-like cap: a mismatched marker cannot dominate.
                    let s = (5.0 / r.length().max(5.0)).sqrt();
                    out.push(r.x * s);
                    out.push(r.y * s);
                }
                None => {
                    out.push(0.0);
                    out.push(0.0);
                }
            }
        }
    };
    let mut r0 = Vec::new();
    let mut r1 = Vec::new();
    for _ in 0..4 {
        residuals(q, t, &mut r0);
        let mut jt_j = [[0.0f64; 6]; 6];
        let mut jt_r = [0.0f64; 6];
        let mut cols: Vec<Vec<f64>> = Vec::with_capacity(6);
        for k in 0..6 {
            let (qq, tt) = if k < 3 {
                let mut w = DVec3::ZERO;
                w[k] = 1e-7;
                (small_rotation(w) * q, small_rotation(w) * t)
            } else {
                let mut d = DVec3::ZERO;
                d[k - 3] = 1e-4;
                (q, t + d)
            };
            residuals(qq, tt, &mut r1);
            let h = if k < 3 { 1e-7 } else { 1e-4 };
            cols.push(r1.iter().zip(&r0).map(|(a, b)| (a - b) / h).collect());
        }
        for a in 0..6 {
            for b in 0..6 {
                jt_j[a][b] = cols[a].iter().zip(&cols[b]).map(|(x, y)| x * y).sum();
            }
            jt_r[a] = cols[a].iter().zip(&r0).map(|(x, y)| x * y).sum();
        }
        // Solve (J^T J + lambda I) d = -J^T r by Gaussian elimination.
        let mut m = jt_j;
        let mut v = jt_r.map(|x| -x);
        for (i, row) in m.iter_mut().enumerate() {
            row[i] *= 1.0 + 1e-6;
            row[i] += 1e-9;
        }
        for i in 0..6 {
            let p = (i..6)
                .max_by(|a, b| m[*a][i].abs().total_cmp(&m[*b][i].abs()))
                .unwrap_or(i);
            m.swap(i, p);
            v.swap(i, p);
            if m[i][i].abs() < 1e-18 {
                return (q, t);
            }
            let pivot = m[i];
            for r in i + 1..6 {
                let f = m[r][i] / pivot[i];
                for (x, p) in m[r].iter_mut().zip(pivot.iter()).skip(i) {
                    *x -= f * p;
                }
                v[r] -= f * v[i];
            }
        }
        let mut d = [0.0f64; 6];
        for i in (0..6).rev() {
            let s: f64 = (i + 1..6).map(|c| m[i][c] * d[c]).sum();
            d[i] = (v[i] - s) / m[i][i];
        }
        let w = DVec3::new(d[0], d[1], d[2]);
        let rot = small_rotation(w);
        q = (rot * q).normalize();
        t = rot * t + DVec3::new(d[3], d[4], d[5]);
    }
    (q, t)
}

/// Solves camera poses in the reference camera's frame. Errors list every reason.
pub fn solve_poses(c: &Collector) -> Result<PoseSolve, CalibError> {
    let n = c.cameras.len();
    let mut reasons = Vec::new();
    let progress = c.progress();
    for p in &progress {
        if p.samples < MIN_SAMPLES {
            reasons.push(format!(
                "camera {} saw the wand together with another camera in {} frames; it needs at \
                 least {MIN_SAMPLES}: wave in its view",
                p.id, p.samples
            ));
        }
    }
    if !reasons.is_empty() {
        return Err(CalibError::Refused(reasons));
    }
    let reference = (0..n)
        .max_by_key(|a| {
            (0..n)
                .filter(|b| b != a)
                .map(|b| common(&c.samples, *a, b).len())
                .sum::<usize>()
        })
        .unwrap_or(0);
    let mut poses: Poses = vec![None; n];
    poses[reference] = Some((DQuat::IDENTITY, DVec3::ZERO));
    // Register cameras in order of overlap with those already registered.
    loop {
        let mut best: Option<(usize, usize, usize)> = None; // (camera, via, common)
        for cam in (0..n).filter(|k| poses[*k].is_none()) {
            for via in (0..n).filter(|k| poses[*k].is_some()) {
                let m = common(&c.samples, cam, via).len();
                if best.is_none_or(|(_, _, b)| m > b) {
                    best = Some((cam, via, m));
                }
            }
        }
        let Some((cam, via, m)) = best else { break };
        if m < MIN_COMMON_SAMPLES {
            for k in (0..n).filter(|k| poses[*k].is_none()) {
                reasons.push(format!(
                    "camera {} shares too few wand samples with the other cameras ({m} < \
                     {MIN_COMMON_SAMPLES}): wave where it and its neighbours see the wand at once",
                    c.cameras[k].id
                ));
            }
            return Err(CalibError::Refused(reasons));
        }
        let Some((vq, vt)) = poses[via] else { break };
        // via's camera_from_ref inverted: ref_from_via.
        let (ivq, ivt) = (vq.inverse(), -(vq.inverse() * vt));
        let frames = common(&c.samples, cam, via);
        let mut cp = Vec::new();
        let mut tp = Vec::new();
        for f in &frames {
            if let (Some(a), Some(b)) = (&c.samples[*f][cam], &c.samples[*f][via]) {
                cp.push(a.markers.map(|d| d.point_camera_mm));
                tp.push(b.markers.map(|d| ivq * d.point_camera_mm + ivt));
            }
        }
        // ref_from_cam, then inverted to camera_from_ref.
        let (rq, rt) = register(&cp, &tp).ok_or_else(|| {
            CalibError::Refused(vec![format!(
                "camera {}: no consistent registration to camera {} (the wand views disagree)",
                c.cameras[cam].id, c.cameras[via].id
            )])
        })?;
        poses[cam] = Some((rq.inverse(), -(rq.inverse() * rt)));
    }
    let wand_len = c.objects.wand_length_mm();
    let mut points: SamplePoints = vec![[None; 3]; c.samples.len()];
    let mut length_rms = f64::NAN;
    // Alternating triangulation and per-camera refinement converges slowly (block
    // coordinate descent): 100 rounds take the reprojection error to the noise floor.
    for _ in 0..REFINEMENT_ROUNDS {
        // Triangulate from rays.
        let mut lengths = Vec::new();
        for (s, out) in c.samples.iter().zip(points.iter_mut()) {
            for (m, o) in out.iter_mut().enumerate() {
                let rays: Vec<(DVec3, DVec3)> = s
                    .iter()
                    .enumerate()
                    .filter_map(|(k, v)| {
                        let v = v.as_ref()?;
                        let (q, t) = poses[k]?;
                        let (iq, it) = (q.inverse(), -(q.inverse() * t));
                        Some((it, iq * c.cameras[k].ray(v.markers[m].pixel)))
                    })
                    .collect();
                *o = triangulate(&rays);
            }
            if let [Some(a), _, Some(b)] = *out {
                lengths.push(a.distance(b));
            }
        }
        // The wand's length fixes the scale (rays alone cannot).
        let mean = lengths.iter().sum::<f64>() / lengths.len().max(1) as f64;
        length_rms = (lengths
            .iter()
            .map(|l| (l * wand_len / mean - wand_len).powi(2))
            .sum::<f64>()
            / lengths.len().max(1) as f64)
            .sqrt();
        let s = if mean > 0.0 { wand_len / mean } else { 1.0 };
        for p in points.iter_mut().flatten().flatten() {
            *p *= s;
        }
        for (_, t) in poses.iter_mut().flatten() {
            *t *= s;
        }
        // Refine every camera but the reference on its reprojections.
        for k in 0..n {
            if k == reference {
                continue;
            }
            let Some(pose) = poses[k] else { continue };
            let obs: Vec<(DVec3, DVec2)> = c
                .samples
                .iter()
                .zip(points.iter())
                .filter_map(|(s, p)| Some((s[k].as_ref()?, p)))
                .flat_map(|(v, p)| (0..3).filter_map(move |m| Some((p[m]?, v.markers[m].pixel))))
                .collect();
            poses[k] = Some(refine_camera(&c.cameras[k], pose, &obs));
        }
    }
    Ok((reference, poses, points, length_rms))
}

/// The full solve: poses, then the world frame from L-frame detections (per floor frame, per
/// camera), residuals and grades. Refuses, with every reason, when the result would be bad.
pub fn solve(c: &Collector, floor_frames: &[Vec<Vec<Detection>>]) -> Result<Solution, CalibError> {
    let (reference, poses, points, length_rms) = solve_poses(c)?;
    let ref_from_world = floor_frame(c, &poses, floor_frames)?;
    let world_from_ref = ref_from_world.inverse();
    let progress = c.progress();
    let mut cameras = Vec::new();
    let mut reasons = Vec::new();
    for (k, cam) in c.cameras.iter().enumerate() {
        let Some((q, t)) = poses[k] else { continue };
        let mut px2 = 0.0;
        let mut mm2 = 0.0;
        let mut count = 0usize;
        for (s, p) in c.samples.iter().zip(points.iter()) {
            let Some(v) = &s[k] else { continue };
            for (x, marker) in p.iter().zip(v.markers.iter()) {
                let Some(x) = x else { continue };
                let pc = q * *x + t;
                if let Some(proj) = cam.project(pc) {
                    px2 += (proj - marker.pixel).length_squared();
                    let ray = cam.ray(marker.pixel);
                    mm2 += (pc - ray * pc.dot(ray)).length_squared();
                    count += 1;
                }
            }
        }
        let residual_px = (px2 / count.max(1) as f64).sqrt();
        if residual_px > MAX_RESIDUAL_PX {
            reasons.push(format!(
                "camera {}: reprojection error {residual_px:.2} px exceeds {MAX_RESIDUAL_PX} px \
                 (was the camera moved during the wave?)",
                cam.id
            ));
        }
        let ref_from_camera = DAffine3::from_rotation_translation(q.inverse(), -(q.inverse() * t));
        cameras.push(SolvedCamera {
            id: cam.id,
            serial: cam.serial.clone(),
            intrinsics: cam.intrinsics,
            world_from_camera: world_from_ref * ref_from_camera,
            residual_px,
            residual_mm: (mm2 / count.max(1) as f64).sqrt(),
            samples: progress[k].samples,
            covered_cells: progress[k].covered_cells,
        });
    }
    if !reasons.is_empty() {
        return Err(CalibError::Refused(reasons));
    }
    Ok(Solution {
        cameras,
        reference_camera: c.cameras[reference].id,
        wand_length_rms_mm: length_rms,
        samples: c.samples.len(),
    })
}

/// ref_from_world from the L-frame: corner = origin (moved down to the floor by the marker
/// radius), +X along the short arm, +Z along the long arm, +Y up.
fn floor_frame(
    c: &Collector,
    poses: &Poses,
    floor_frames: &[Vec<Vec<Detection>>],
) -> Result<DAffine3, CalibError> {
    let l = c.objects.lframe;
    // Rays of every detection, grouped by proximity of their depth points in the ref frame.
    let mut clusters: Vec<(DVec3, Vec<(DVec3, DVec3)>)> = Vec::new();
    for frame in floor_frames {
        for (k, dets) in frame.iter().enumerate().take(c.cameras.len()) {
            let Some((q, t)) = poses[k] else { continue };
            let (iq, it) = (q.inverse(), -(q.inverse() * t));
            for d in dets {
                let p = iq * d.point_camera_mm + it;
                let ray = (it, iq * c.cameras[k].ray(d.pixel));
                match clusters.iter_mut().find(|(c, _)| c.distance(p) < 150.0) {
                    Some((_, rays)) => rays.push(ray),
                    None => clusters.push((p, vec![ray])),
                }
            }
        }
    }
    // Points seen in most floor frames by at least two cameras are the L-frame's.
    let min_rays = floor_frames.len().max(1);
    let pts: Vec<DVec3> = clusters
        .iter()
        .filter(|(_, rays)| rays.len() >= min_rays)
        .filter_map(|(_, rays)| triangulate(rays))
        .collect();
    let hyp = (l.x_arm_mm.powi(2) + l.z_arm_mm.powi(2)).sqrt();
    let tol = 40.0;
    for (i, o) in pts.iter().enumerate() {
        for (j, x) in pts.iter().enumerate() {
            for (k, z) in pts.iter().enumerate() {
                if i == j || j == k || i == k {
                    continue;
                }
                if (o.distance(*x) - l.x_arm_mm).abs() < tol
                    && (o.distance(*z) - l.z_arm_mm).abs() < tol
                    && (x.distance(*z) - hyp).abs() < tol
                {
                    let ax = (*x - *o).normalize();
                    let az0 = (*z - *o).normalize();
                    let ay = az0.cross(ax).normalize();
                    let az = ax.cross(ay);
                    let origin = *o - ay * l.marker_radius_mm;
                    return Ok(DAffine3::from_mat3_translation(
                        DMat3::from_cols(ax, ay, az),
                        origin,
                    ));
                }
            }
        }
    }
    Err(CalibError::Refused(vec![format!(
        "no L-frame found ({} candidate points seen by two or more cameras): lay it flat on the \
         floor where at least two cameras see all three of its markers",
        pts.len()
    )]))
}
