//! Per-camera marker detection (paper Sect. 3.3): IR threshold -> connected components ->
//! rejection by area and shape -> intensity-weighted sub-pixel centroid -> robust blob depth
//! -> deprojection (Eq. 1) -> world frame -> capture-volume filter.
//!
//! Connected components are found on run-length encoded rows with a union-find over the
//! runs (8-connectivity), so the working memory is proportional to the number of bright runs,
//! not to the frame size. All of it lives in a caller-owned [`DetectScratch`].

use core::fmt;

use glam::{Vec2, Vec3};
use heapless::Vec as HVec;

use crate::frame::{CameraModel, CaptureVolume, DepthFrame, FrameError, IrFrame};
use crate::math;

/// Bright runs per frame before the detector stops and flags an overflow.
pub const MAX_RUNS: usize = 16_384;
/// Connected components per frame before the detector flags an overflow.
pub const MAX_COMPONENTS: usize = 1024;
/// Observations all cameras of one frame set can contribute.
pub const MAX_OBSERVATIONS: usize = 512;
/// Depth samples gathered per blob (blob pixels plus rim).
const MAX_DEPTH_SAMPLES: usize = 1024;

const NO_COMPONENT: u16 = u16::MAX;

/// Detector settings. Defaults suit 14 mm markers at 0.5-4 m in the 848x480 mode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectorConfig {
    /// IR pixels at or above this value are marker candidates (markers saturate the IR).
    pub ir_threshold: u8,
    /// Smallest accepted blob, in pixels.
    pub min_area_px: u32,
    /// Largest accepted blob, in pixels.
    pub max_area_px: u32,
    /// Largest accepted bounding-box aspect ratio (long side / short side); motion blur
    /// stretches markers, lens flares and edges are long.
    pub max_aspect_ratio: f32,
    /// Smallest accepted area / bounding-box area (a disc fills about 0.785).
    pub min_fill_ratio: f32,
    /// Width of the ring around the blob whose depth is used when the blob itself has too
    /// few valid depth pixels.
    pub rim_px: u16,
    /// Valid blob depth pixels needed before the rim is consulted.
    pub min_valid_depth_px: u16,
    /// Marker sphere radius: the blob's depth is its front surface, the rim's is the surface
    /// it sits on; both are moved by this much to the sphere centre.
    pub marker_radius_mm: f32,
    /// Samples farther than this behind the nearest quartile are treated as background.
    pub near_window_mm: f32,
    /// Depths outside [min, max] are treated as invalid.
    pub min_depth_mm: f32,
    pub max_depth_mm: f32,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            ir_threshold: 200,
            min_area_px: 3,
            max_area_px: 600,
            max_aspect_ratio: 3.0,
            min_fill_ratio: 0.35,
            rim_px: 2,
            min_valid_depth_px: 3,
            marker_radius_mm: 7.0,
            near_window_mm: 60.0,
            min_depth_mm: 300.0,
            max_depth_mm: 4500.0,
        }
    }
}

/// One marker seen by one camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    pub camera_id: u8,
    /// Marker centre in the world frame.
    pub position_world_mm: Vec3,
    /// Intensity-weighted blob centroid (pixel centres at integer coordinates).
    pub centroid_px: Vec2,
    /// Depth of the marker centre along the optical axis.
    pub depth_mm: f32,
    pub area_px: u32,
    pub peak_intensity: u8,
}

/// Observations of one frame set (all cameras), with a count of those that did not fit.
#[derive(Debug, Default)]
pub struct Observations {
    items: HVec<Observation, MAX_OBSERVATIONS>,
    overflowed: u32,
}

impl Observations {
    pub const fn new() -> Self {
        Self {
            items: HVec::new(),
            overflowed: 0,
        }
    }

    pub fn clear(&mut self) {
        self.items.clear();
        self.overflowed = 0;
    }

    pub fn as_slice(&self) -> &[Observation] {
        &self.items
    }

    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Observations dropped because the set was full.
    pub fn overflowed(&self) -> u32 {
        self.overflowed
    }

    /// Adds one; counts it as overflow when full.
    pub fn push(&mut self, o: Observation) -> bool {
        if self.items.push(o).is_ok() {
            true
        } else {
            self.overflowed = self.overflowed.saturating_add(1);
            false
        }
    }
}

/// What the detector did with one frame; every rejection is counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DetectStats {
    pub runs: u32,
    pub components: u32,
    pub rejected_area: u32,
    pub rejected_shape: u32,
    pub rejected_no_depth: u32,
    pub rejected_outside_volume: u32,
    pub observations: u32,
    /// More than [`MAX_RUNS`] bright runs: rows after the overflow were not examined.
    pub run_overflow: bool,
    /// More than [`MAX_COMPONENTS`] components: the extra ones were dropped.
    pub component_overflow: bool,
    /// The observation set was full.
    pub observation_overflow: bool,
}

/// Why a frame could not be examined at all.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DetectError {
    Frame(FrameError),
    /// `min_depth_mm`/`max_depth_mm` are not a finite, ordered positive range, or other
    /// settings are out of range.
    BadConfig(&'static str),
}

impl From<FrameError> for DetectError {
    fn from(e: FrameError) -> Self {
        Self::Frame(e)
    }
}

impl fmt::Display for DetectError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Frame(e) => write!(f, "detection: {e}"),
            Self::BadConfig(what) => write!(f, "detector configuration: {what}"),
        }
    }
}

#[derive(Clone, Copy, Debug, Default)]
struct Run {
    row: u16,
    start: u16,
    /// Inclusive.
    end: u16,
}

#[derive(Clone, Copy, Debug, Default)]
struct Component {
    area: u32,
    weight_sum: u64,
    weighted_x: u64,
    weighted_y: u64,
    peak: u8,
    min_x: u16,
    max_x: u16,
    min_y: u16,
    max_y: u16,
}

/// Working memory of the detector, allocated once by the caller (about 300 KB; box it).
#[derive(Debug)]
pub struct DetectScratch {
    runs: [Run; MAX_RUNS],
    parent: [u16; MAX_RUNS],
    component_of_root: [u16; MAX_RUNS],
    components: [Component; MAX_COMPONENTS],
    depth_samples: [f32; MAX_DEPTH_SAMPLES],
}

impl Default for DetectScratch {
    fn default() -> Self {
        Self::new()
    }
}

impl DetectScratch {
    pub fn new() -> Self {
        Self {
            runs: [Run::default(); MAX_RUNS],
            parent: [0; MAX_RUNS],
            component_of_root: [NO_COMPONENT; MAX_RUNS],
            components: [Component::default(); MAX_COMPONENTS],
            depth_samples: [0.0; MAX_DEPTH_SAMPLES],
        }
    }
}

fn find(parent: &mut [u16], mut i: u16) -> u16 {
    while parent[i as usize] != i {
        let grand = parent[parent[i as usize] as usize];
        parent[i as usize] = grand;
        i = grand;
    }
    i
}

fn union(parent: &mut [u16], a: u16, b: u16) {
    let ra = find(parent, a);
    let rb = find(parent, b);
    if ra < rb {
        parent[rb as usize] = ra;
    } else if rb < ra {
        parent[ra as usize] = rb;
    }
}

impl DetectorConfig {
    fn validate(&self) -> Result<(), DetectError> {
        if !(self.min_depth_mm.is_finite()
            && self.max_depth_mm.is_finite()
            && self.min_depth_mm > 0.0
            && self.min_depth_mm < self.max_depth_mm)
        {
            return Err(DetectError::BadConfig(
                "min_depth_mm and max_depth_mm must be finite with 0 < min < max",
            ));
        }
        if self.min_area_px == 0 || self.min_area_px > self.max_area_px {
            return Err(DetectError::BadConfig(
                "min_area_px must be >= 1 and <= max_area_px",
            ));
        }
        if !(self.max_aspect_ratio.is_finite() && self.max_aspect_ratio >= 1.0) {
            return Err(DetectError::BadConfig("max_aspect_ratio must be >= 1"));
        }
        if !(self.min_fill_ratio.is_finite() && (0.0..=1.0).contains(&self.min_fill_ratio)) {
            return Err(DetectError::BadConfig("min_fill_ratio must be in [0, 1]"));
        }
        if !(self.marker_radius_mm.is_finite()
            && self.marker_radius_mm >= 0.0
            && self.near_window_mm.is_finite()
            && self.near_window_mm > 0.0)
        {
            return Err(DetectError::BadConfig(
                "marker_radius_mm must be >= 0 and near_window_mm > 0",
            ));
        }
        Ok(())
    }
}

/// Detects the markers of one camera's frame pair and appends them to `out`.
///
/// The IR and depth frames must have the camera's intrinsic size. Observations outside
/// `volume` are rejected and counted.
pub fn detect_markers(
    ir: &IrFrame<'_>,
    depth: &DepthFrame<'_>,
    camera: &CameraModel,
    volume: &CaptureVolume,
    config: &DetectorConfig,
    scratch: &mut DetectScratch,
    out: &mut Observations,
) -> Result<DetectStats, DetectError> {
    config.validate()?;
    let size = camera.intrinsics().size;
    if ir.size() != size {
        return Err(FrameError::SizeMismatch {
            expected: size,
            actual: ir.size(),
        }
        .into());
    }
    if depth.size() != size {
        return Err(FrameError::SizeMismatch {
            expected: size,
            actual: depth.size(),
        }
        .into());
    }
    let mut stats = DetectStats::default();
    let n_runs = label_runs(ir, config.ir_threshold, scratch, &mut stats);
    let n_components = collect_components(ir, config.ir_threshold, n_runs, scratch, &mut stats);

    for c in 0..n_components {
        let comp = scratch.components[c];
        if comp.area < config.min_area_px || comp.area > config.max_area_px {
            stats.rejected_area += 1;
            continue;
        }
        let bw = (comp.max_x - comp.min_x + 1) as f32;
        let bh = (comp.max_y - comp.min_y + 1) as f32;
        let aspect = if bw > bh { bw / bh } else { bh / bw };
        let fill = comp.area as f32 / (bw * bh);
        if aspect > config.max_aspect_ratio || fill < config.min_fill_ratio {
            stats.rejected_shape += 1;
            continue;
        }
        let centroid = Vec2::new(
            comp.weighted_x as f32 / comp.weight_sum as f32,
            comp.weighted_y as f32 / comp.weight_sum as f32,
        );
        let Some(depth_mm) = blob_depth_mm(ir, depth, &comp, config, &mut scratch.depth_samples)
        else {
            stats.rejected_no_depth += 1;
            continue;
        };
        let p_camera = camera.intrinsics().deproject(centroid, depth_mm);
        let p_world = camera.world_from_camera().transform_point3(p_camera);
        if !p_world.is_finite() || !volume.contains(p_world) {
            stats.rejected_outside_volume += 1;
            continue;
        }
        let accepted = out.push(Observation {
            camera_id: camera.id(),
            position_world_mm: p_world,
            centroid_px: centroid,
            depth_mm,
            area_px: comp.area,
            peak_intensity: comp.peak,
        });
        if accepted {
            stats.observations += 1;
        } else {
            stats.observation_overflow = true;
        }
    }
    Ok(stats)
}

/// Pass 1: bright runs per row, unioned with the overlapping runs of the row above.
fn label_runs(
    ir: &IrFrame<'_>,
    threshold: u8,
    scratch: &mut DetectScratch,
    stats: &mut DetectStats,
) -> usize {
    let width = ir.size().width() as usize;
    let height = ir.size().height() as usize;
    let mut n = 0usize;
    let mut prev_begin = 0usize;
    let mut prev_end = 0usize;
    'rows: for y in 0..height {
        let row = ir.row(y);
        let cur_begin = n;
        let mut scan = prev_begin;
        let mut x = 0usize;
        while x < width {
            // Most of an IR row is dark: skip it 16 pixels at a time (a max over a fixed
            // chunk, which the compiler vectorizes; a byte-at-a-time scan ran at half this
            // speed or less depending on how the crate's code was laid out).
            while x + 16 <= width && row[x..x + 16].iter().fold(0u8, |m, &v| m.max(v)) < threshold {
                x += 16;
            }
            if x >= width {
                break;
            }
            if row[x] < threshold {
                x += 1;
                continue;
            }
            let start = x;
            while x < width && row[x] >= threshold {
                x += 1;
            }
            let end = x - 1;
            if n == MAX_RUNS {
                stats.run_overflow = true;
                break 'rows;
            }
            scratch.runs[n] = Run {
                row: y as u16,
                start: start as u16,
                end: end as u16,
            };
            scratch.parent[n] = n as u16;
            // Runs of the previous row are sorted by start; skip those ending left of us.
            while scan < prev_end && (scratch.runs[scan].end as usize) + 1 < start {
                scan += 1;
            }
            let mut k = scan;
            while k < prev_end && (scratch.runs[k].start as usize) <= end + 1 {
                union(&mut scratch.parent, k as u16, n as u16);
                k += 1;
            }
            n += 1;
        }
        prev_begin = cur_begin;
        prev_end = n;
    }
    stats.runs = n as u32;
    n
}

/// Pass 2: accumulate area, intensity-weighted moments, peak and bounding box per component.
fn collect_components(
    ir: &IrFrame<'_>,
    threshold: u8,
    n_runs: usize,
    scratch: &mut DetectScratch,
    stats: &mut DetectStats,
) -> usize {
    let mut n_components = 0usize;
    for i in 0..n_runs {
        scratch.component_of_root[i] = NO_COMPONENT;
    }
    for i in 0..n_runs {
        let root = find(&mut scratch.parent, i as u16) as usize;
        let mut c = scratch.component_of_root[root];
        if c == NO_COMPONENT {
            if n_components == MAX_COMPONENTS {
                stats.component_overflow = true;
                continue;
            }
            c = n_components as u16;
            scratch.component_of_root[root] = c;
            let r = scratch.runs[i];
            scratch.components[n_components] = Component {
                min_x: r.start,
                max_x: r.end,
                min_y: r.row,
                max_y: r.row,
                ..Component::default()
            };
            n_components += 1;
        }
        let run = scratch.runs[i];
        let comp = &mut scratch.components[c as usize];
        let row = ir.row(run.row as usize);
        for x in run.start..=run.end {
            let v = row[x as usize];
            let w = (v - threshold) as u64 + 1;
            comp.weight_sum += w;
            comp.weighted_x += w * x as u64;
            comp.weighted_y += w * run.row as u64;
            comp.peak = comp.peak.max(v);
        }
        comp.area += (run.end - run.start) as u32 + 1;
        comp.min_x = comp.min_x.min(run.start);
        comp.max_x = comp.max_x.max(run.end);
        comp.min_y = comp.min_y.min(run.row);
        comp.max_y = comp.max_y.max(run.row);
    }
    stats.components = n_components as u32;
    n_components
}

/// Robust depth of a marker centre.
///
/// A marker saturates the IR, and the D415 often has no depth on its saturated centre. The
/// valid depth pixels of the blob (its front surface, moved back by the marker radius) are
/// used when there are at least `min_valid_depth_px` of them; otherwise the rim around the
/// blob (the surface the marker sits on, moved forward by the radius) joins them. Of the
/// samples, those more than `near_window_mm` behind the first quartile are background seen
/// past the body's edge and are dropped; the median of the rest is the answer.
fn blob_depth_mm(
    ir: &IrFrame<'_>,
    depth: &DepthFrame<'_>,
    comp: &Component,
    config: &DetectorConfig,
    samples: &mut [f32; MAX_DEPTH_SAMPLES],
) -> Option<f32> {
    let width = ir.size().width();
    let height = ir.size().height();
    let valid = |d: f32| d >= config.min_depth_mm && d <= config.max_depth_mm;
    let mut n = 0usize;
    for y in comp.min_y..=comp.max_y {
        let row = ir.row(y as usize);
        for x in comp.min_x..=comp.max_x {
            if row[x as usize] < config.ir_threshold || n == MAX_DEPTH_SAMPLES {
                continue;
            }
            if let Some(d) = depth.depth_mm(x as usize, y as usize).filter(|d| valid(*d)) {
                samples[n] = d + config.marker_radius_mm;
                n += 1;
            }
        }
    }
    if n < config.min_valid_depth_px as usize {
        let r = config.rim_px;
        let x0 = comp.min_x.saturating_sub(r);
        let y0 = comp.min_y.saturating_sub(r);
        let x1 = comp.max_x.saturating_add(r).min(width - 1);
        let y1 = comp.max_y.saturating_add(r).min(height - 1);
        for y in y0..=y1 {
            let row = ir.row(y as usize);
            for x in x0..=x1 {
                if row[x as usize] >= config.ir_threshold || n == MAX_DEPTH_SAMPLES {
                    continue;
                }
                if let Some(d) = depth.depth_mm(x as usize, y as usize).filter(|d| valid(*d)) {
                    samples[n] = d - config.marker_radius_mm;
                    n += 1;
                }
            }
        }
    }
    if n == 0 {
        return None;
    }
    let samples = &mut samples[..n];
    samples.sort_unstable_by(f32::total_cmp);
    let cutoff = samples[n / 4] + config.near_window_mm;
    let keep = samples.iter().take_while(|d| **d <= cutoff).count();
    math::median_in_place(&mut samples[..keep])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{FrameSize, Intrinsics};
    use glam::Affine3A;

    const W: usize = 64;
    const H: usize = 48;

    fn camera() -> CameraModel {
        let k = Intrinsics {
            size: FrameSize::new(W as u16, H as u16).unwrap(),
            fx: 50.0,
            fy: 50.0,
            ppx: 31.5,
            ppy: 23.5,
        };
        CameraModel::new(2, k, Affine3A::IDENTITY).unwrap()
    }

    fn volume() -> CaptureVolume {
        CaptureVolume::new(Vec3::splat(-5000.0), Vec3::splat(5000.0)).unwrap()
    }

    fn disc(ir: &mut [u8], depth: &mut [u16], cx: f32, cy: f32, r: f32, z: u16) {
        for y in 0..H {
            for x in 0..W {
                let d2 = (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2);
                if d2 <= r * r {
                    ir[y * W + x] = 255;
                    depth[y * W + x] = z;
                }
            }
        }
    }

    fn run(ir: &[u8], depth: &[u16], cfg: &DetectorConfig) -> (Observations, DetectStats) {
        let size = FrameSize::new(W as u16, H as u16).unwrap();
        let irf = IrFrame::new(size, ir).unwrap();
        let df = DepthFrame::new(size, 1.0, depth).unwrap();
        let mut scratch = DetectScratch::new();
        let mut out = Observations::new();
        let stats =
            detect_markers(&irf, &df, &camera(), &volume(), cfg, &mut scratch, &mut out).unwrap();
        (out, stats)
    }

    #[test]
    fn symmetric_discs_give_exact_centroids_and_depths() {
        let mut ir = [10u8; W * H];
        let mut depth = [3000u16; W * H];
        disc(&mut ir, &mut depth, 10.0, 10.0, 2.5, 1000);
        disc(&mut ir, &mut depth, 40.5, 30.5, 3.0, 2000);
        let (out, stats) = run(&ir, &depth, &DetectorConfig::default());
        assert_eq!(stats.components, 2);
        assert_eq!(out.len(), 2);
        let a = out.as_slice()[0];
        assert!((a.centroid_px - Vec2::new(10.0, 10.0)).length() < 1e-4);
        assert!((a.depth_mm - 1007.0).abs() < 1e-3);
        let b = out.as_slice()[1];
        assert!((b.centroid_px - Vec2::new(40.5, 30.5)).length() < 1e-4);
        let expect = camera()
            .intrinsics()
            .deproject(Vec2::new(40.5, 30.5), 2007.0);
        assert!((b.position_world_mm - expect).length() < 1e-3);
        assert_eq!(b.camera_id, 2);
        assert_eq!(b.peak_intensity, 255);
    }

    #[test]
    fn u_shape_is_one_component() {
        // Two vertical bars joined at the bottom: the union-find must merge them.
        let mut ir = [0u8; W * H];
        let depth = [1500u16; W * H];
        for y in 5..15 {
            ir[y * W + 5] = 255;
            ir[y * W + 9] = 255;
        }
        for x in 5..=9 {
            ir[15 * W + x] = 255;
        }
        let cfg = DetectorConfig {
            min_fill_ratio: 0.0,
            max_aspect_ratio: 10.0,
            ..DetectorConfig::default()
        };
        let (out, stats) = run(&ir, &depth, &cfg);
        assert_eq!(stats.components, 1);
        assert_eq!(out.len(), 1);
        assert_eq!(out.as_slice()[0].area_px, 25);
    }

    #[test]
    fn diagonal_pixels_are_eight_connected() {
        let mut ir = [0u8; W * H];
        let depth = [1500u16; W * H];
        for i in 0..4 {
            ir[(10 + i) * W + 10 + i] = 255;
        }
        let cfg = DetectorConfig {
            min_fill_ratio: 0.0,
            ..DetectorConfig::default()
        };
        let (_, stats) = run(&ir, &depth, &cfg);
        assert_eq!(stats.components, 1);
    }

    #[test]
    fn rejections_are_counted() {
        let mut ir = [0u8; W * H];
        let mut depth = [1500u16; W * H];
        ir[2 * W + 2] = 255; // too small
        for x in 20..40 {
            ir[40 * W + x] = 255; // a line: bad shape
            ir[41 * W + x] = 255;
        }
        disc(&mut ir, &mut depth, 50.0, 10.0, 2.5, 0); // no depth anywhere near
        for y in 6..15 {
            for x in 46..55 {
                if ir[y * W + x] < 200 {
                    depth[y * W + x] = 0;
                }
            }
        }
        let (out, stats) = run(&ir, &depth, &DetectorConfig::default());
        assert!(out.is_empty());
        assert_eq!(stats.rejected_area, 1);
        assert_eq!(stats.rejected_shape, 1);
        assert_eq!(stats.rejected_no_depth, 1);
    }

    #[test]
    fn invalid_centre_falls_back_to_rim_and_ignores_background() {
        let mut ir = [10u8; W * H];
        let mut depth = [1500u16; W * H]; // the body surface
        disc(&mut ir, &mut depth, 20.0, 20.0, 2.5, 0); // saturated centre: no depth
        // the right half of the rim sees far background past the body's edge
        for y in 0..H {
            for x in 21..W {
                if ir[y * W + x] < 200 {
                    depth[y * W + x] = 3500;
                }
            }
        }
        let (out, _) = run(&ir, &depth, &DetectorConfig::default());
        assert_eq!(out.len(), 1);
        assert!((out.as_slice()[0].depth_mm - 1493.0).abs() < 1e-3);
    }

    #[test]
    fn outside_volume_and_overflow_flags() {
        let mut ir = [10u8; W * H];
        let mut depth = [3000u16; W * H];
        disc(&mut ir, &mut depth, 10.0, 10.0, 2.5, 1000);
        let size = FrameSize::new(W as u16, H as u16).unwrap();
        let irf = IrFrame::new(size, &ir).unwrap();
        let df = DepthFrame::new(size, 1.0, &depth).unwrap();
        let mut scratch = DetectScratch::new();
        let small = CaptureVolume::new(Vec3::splat(-10.0), Vec3::splat(10.0)).unwrap();
        let mut out = Observations::new();
        let cfg = DetectorConfig::default();
        let s = detect_markers(&irf, &df, &camera(), &small, &cfg, &mut scratch, &mut out).unwrap();
        assert_eq!(s.rejected_outside_volume, 1);
        for _ in 0..MAX_OBSERVATIONS {
            out.push(Observation {
                camera_id: 0,
                position_world_mm: Vec3::ZERO,
                centroid_px: Vec2::ZERO,
                depth_mm: 1.0,
                area_px: 1,
                peak_intensity: 255,
            });
        }
        let s = detect_markers(
            &irf,
            &df,
            &camera(),
            &volume(),
            &cfg,
            &mut scratch,
            &mut out,
        )
        .unwrap();
        assert!(s.observation_overflow);
        assert_eq!(out.overflowed(), 1);
    }

    #[test]
    fn run_overflow_is_flagged_not_a_panic() {
        // A checkerboard of bright pixels at full D415 size makes more runs than fit.
        let size = FrameSize::D415_DEFAULT;
        let n = size.pixel_count();
        let mut ir = std::vec![0u8; n];
        for (i, p) in ir.iter_mut().enumerate() {
            if (i % 848 + i / 848) % 2 == 0 {
                *p = 255;
            }
        }
        let depth = std::vec![1000u16; n];
        let k = Intrinsics {
            size,
            fx: 640.0,
            fy: 640.0,
            ppx: 423.5,
            ppy: 239.5,
        };
        let cam = CameraModel::new(0, k, Affine3A::IDENTITY).unwrap();
        let mut scratch = std::boxed::Box::new(DetectScratch::new());
        let mut out = Observations::new();
        let irf = IrFrame::new(size, &ir[..n]).unwrap();
        let df = DepthFrame::new(size, 1.0, &depth[..n]).unwrap();
        let cfg = DetectorConfig::default();
        let s = detect_markers(&irf, &df, &cam, &volume(), &cfg, &mut scratch, &mut out).unwrap();
        assert!(s.run_overflow);
        assert_eq!(s.runs as usize, MAX_RUNS);
    }

    #[test]
    fn wrong_sizes_and_bad_config_are_errors() {
        let size = FrameSize::new(8, 8).unwrap();
        let ir = [0u8; 64];
        let depth = [0u16; 64];
        let irf = IrFrame::new(size, &ir).unwrap();
        let df = DepthFrame::new(size, 1.0, &depth).unwrap();
        let mut scratch = DetectScratch::new();
        let mut out = Observations::new();
        let cfg = DetectorConfig::default();
        let e = detect_markers(
            &irf,
            &df,
            &camera(),
            &volume(),
            &cfg,
            &mut scratch,
            &mut out,
        );
        assert!(matches!(
            e,
            Err(DetectError::Frame(FrameError::SizeMismatch { .. }))
        ));
        let bad = DetectorConfig {
            min_depth_mm: f32::NAN,
            ..cfg
        };
        let full = [0u8; W * H];
        let fulld = [0u16; W * H];
        let s2 = FrameSize::new(W as u16, H as u16).unwrap();
        let irf = IrFrame::new(s2, &full).unwrap();
        let df = DepthFrame::new(s2, 1.0, &fulld).unwrap();
        let e = detect_markers(
            &irf,
            &df,
            &camera(),
            &volume(),
            &bad,
            &mut scratch,
            &mut out,
        );
        assert!(matches!(e, Err(DetectError::BadConfig(_))));
    }
}
