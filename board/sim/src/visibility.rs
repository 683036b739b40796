//! Which markers a camera sees, shared by the image-level cameras and the point-level
//! simulator so both apply the same visibility model.

use democap_core::body::MARKER_COUNT;
use democap_core::frame::Intrinsics;
use glam::{Affine3A, Vec2};

use crate::body::{Capsule, MARKER_RADIUS_MM, MarkerState};
use crate::config::{ModeConfig, NoiseConfig};
use crate::geometry::ray_capsule;
use crate::rng::Rng;

/// Most sub-discs drawn along a blurred marker's streak.
pub const MAX_BLUR_STEPS: usize = 16;
/// Width of a marker disc's edge, where it falls from saturation to the background, px.
pub const MARKER_EDGE_PX: f32 = 2.0;

/// Where a marker's disc goes in the image.
#[derive(Clone, Copy, Debug, Default)]
pub struct MarkerImage {
    /// Sub-disc centres along the streak (one without blur).
    pub centres: [Vec2; MAX_BLUR_STEPS],
    pub steps: usize,
    /// Saturated radius in px.
    pub radius_px: f32,
    /// Depth of the marker centre along the optical axis, mm.
    pub depth_mm: f32,
    /// Half the streak's length, px (for the overlap test).
    pub half_streak_px: f32,
}

/// One camera's view of the markers at one instant.
#[derive(Clone, Copy, Debug)]
pub struct Visibility {
    pub geometric_visible: [bool; MARKER_COUNT],
    pub drawn: [bool; MARKER_COUNT],
    pub images: [MarkerImage; MARKER_COUNT],
}

impl Default for Visibility {
    fn default() -> Self {
        Self {
            geometric_visible: [false; MARKER_COUNT],
            drawn: [false; MARKER_COUNT],
            images: [MarkerImage::default(); MARKER_COUNT],
        }
    }
}

/// Decides which markers a camera sees and where their discs go: range, field of view
/// (with a border margin), facing, occlusion by any capsule on the ray to the centre,
/// occlusion by a nearer marker whose disc overlaps, then missed detections. `blur` gives
/// the markers at the start and end of the exposure to streak the discs. Capsules are in
/// the camera frame.
#[allow(clippy::too_many_arguments)] // one camera's whole view of one instant
pub fn place_markers(
    k: &Intrinsics,
    camera_from_world: &Affine3A,
    mode: &ModeConfig,
    nz: &NoiseConfig,
    markers_mid: &[MarkerState; MARKER_COUNT],
    blur: Option<(&[MarkerState; MARKER_COUNT], &[MarkerState; MARKER_COUNT])>,
    capsules: &[Capsule],
    rng: &mut Rng,
    out: &mut Visibility,
) {
    let cos_max = nz.marker_max_view_angle_deg.to_radians().cos();
    let w = k.size.width() as f32;
    let h = k.size.height() as f32;
    let mut order = [0usize; MARKER_COUNT];
    let mut n_visible = 0usize;
    for i in 0..MARKER_COUNT {
        out.geometric_visible[i] = false;
        out.drawn[i] = false;
        let m = markers_mid[i];
        let c = camera_from_world.transform_point3(m.position_mm);
        if !c.is_finite() || c.z < mode.min_depth_mm || c.z > mode.max_depth_mm {
            continue;
        }
        let Some(px) = k.project(c) else { continue };
        let r_geo = k.fx * MARKER_RADIUS_MM / c.z;
        let r_sat = (r_geo * nz.marker_bloom).max(nz.marker_min_radius_px);
        let margin = r_sat + MARKER_EDGE_PX + 1.0;
        if px.x < margin || px.y < margin || px.x > w - 1.0 - margin || px.y > h - 1.0 - margin {
            continue;
        }
        let dist = c.length();
        let to_camera = -c / dist;
        // A zero normal is a free sphere (a calibration prop): visible from every side.
        let normal = camera_from_world.transform_vector3(m.normal);
        if normal.length_squared() > 0.5 && normal.dot(to_camera) < cos_max {
            continue;
        }
        let dir = c / dist;
        let hidden = capsules.iter().any(|cap| {
            ray_capsule(dir, cap.a, cap.b, cap.radius_mm)
                .is_some_and(|t| t < dist - 0.5 * MARKER_RADIUS_MM)
        });
        if hidden {
            continue;
        }
        out.geometric_visible[i] = true;
        let mut img = MarkerImage {
            radius_px: r_sat,
            depth_mm: c.z,
            steps: 1,
            ..MarkerImage::default()
        };
        img.centres[0] = px;
        if let Some((start, end)) = blur {
            let p0 = k.project(camera_from_world.transform_point3(start[i].position_mm));
            let p1 = k.project(camera_from_world.transform_point3(end[i].position_mm));
            if let (Some(p0), Some(p1)) = (p0, p1) {
                let len = p0.distance(p1);
                if len > 0.25 {
                    let steps = ((len / 0.5).ceil() as usize + 1).min(MAX_BLUR_STEPS);
                    for s in 0..steps {
                        img.centres[s] = p0.lerp(p1, s as f32 / (steps - 1) as f32);
                    }
                    img.steps = steps;
                    img.half_streak_px = 0.5 * len;
                }
            }
        }
        out.images[i] = img;
        order[n_visible] = i;
        n_visible += 1;
    }
    // Nearer markers first; a disc overlapping a nearer drawn disc is hidden by it.
    let order = &mut order[..n_visible];
    order.sort_unstable_by(|a, b| out.images[*a].depth_mm.total_cmp(&out.images[*b].depth_mm));
    for (rank, &i) in order.iter().enumerate() {
        let a = out.images[i];
        let reach_a = a.radius_px + MARKER_EDGE_PX + a.half_streak_px;
        let centre_a = a.centres[a.steps / 2];
        let covered = order[..rank].iter().any(|&j| {
            if !out.drawn[j] {
                return false;
            }
            let b = out.images[j];
            let reach_b = b.radius_px + MARKER_EDGE_PX + b.half_streak_px;
            centre_a.distance(b.centres[b.steps / 2]) < reach_a + reach_b + 1.0
        });
        if covered {
            continue;
        }
        // A miss still occludes what is behind it in the image; mark it drawn for the
        // overlap test, then drop it.
        out.drawn[i] = true;
    }
    for &i in order.iter() {
        if out.drawn[i] && rng.chance(nz.miss_probability) {
            out.drawn[i] = false;
        }
    }
}
