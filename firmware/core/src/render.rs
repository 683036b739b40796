//! Dual-view orthographic rendering of the normalized cloud (paper Sect. 3.5).
//!
//! Definition (the training code implements the same, checked by the golden vectors):
//! - A normalized point (x, y, z) in the unit cube is seen by the **front** view at fine
//!   image position u = 800 x (column), v = 800 (1 - y) (row, Y up is image up), with value
//!   z; the **back** view is the front view rotated 180 degrees about Y: x -> 1 - x,
//!   z -> 1 - z, so u = 800 (1 - x), value 1 - z. Values are clamped to [0, 1].
//! - Each view's viewer sits on the side of larger value, so the **nearer point has the
//!   larger value** and "nearest wins" is a maximum; the background is 0.
//! - At 800x800, fine pixel (col c, row r) is covered by a point when
//!   (c + 0.5 - u)^2 + (r + 0.5 - v)^2 <= 10^2 (a disc of radius 10 px).
//! - The 160x160 map is the area downsampling: each output pixel is the mean of its 5x5
//!   fine pixels, summed row by row, left to right, then divided by 25.
//!
//! The renderer never builds the 800x800 image: it rasterizes one band of 5 fine rows at a
//! time into a 5x800 strip and averages only the output columns that a disc touched, so the
//! cost follows the discs' area and the scratch is 16 KB.

use glam::Vec3;
use heapless::Vec as HVec;

use crate::fuse::MAX_CLOUD_POINTS;
use crate::math;

/// Output view side in pixels.
pub const VIEW_SIZE: usize = 160;
/// Fine pixels per output pixel along each axis.
pub const SUPERSAMPLE: usize = 5;
/// Side of the equivalent fine image.
pub const FINE_SIZE: usize = VIEW_SIZE * SUPERSAMPLE;
/// Disc radius at the fine resolution.
pub const DISC_RADIUS_FINE_PX: f32 = 10.0;
/// Pixels of one view.
pub const VIEW_PIXELS: usize = VIEW_SIZE * VIEW_SIZE;
/// Front and back.
pub const VIEW_COUNT: usize = 2;

/// Which of the two opposing views.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum View {
    Front = 0,
    Back = 1,
}

impl View {
    pub const ALL: [View; VIEW_COUNT] = [View::Front, View::Back];

    /// Fine-image position (u, v) and value of a normalized point in this view.
    #[inline]
    pub fn project(self, p: Vec3) -> (f32, f32, f32) {
        let fine = FINE_SIZE as f32;
        let (x, z) = match self {
            View::Front => (p.x, p.z),
            View::Back => (1.0 - p.x, 1.0 - p.z),
        };
        (x * fine, (1.0 - p.y) * fine, z.clamp(0.0, 1.0))
    }
}

/// The model input: [view][row][col], view 0 front, 1 back, contiguous as the
/// network's [2, 1, 160, 160] tensor.
#[derive(Clone, Debug)]
pub struct ViewMaps {
    data: [f32; VIEW_COUNT * VIEW_PIXELS],
}

impl Default for ViewMaps {
    fn default() -> Self {
        Self::new()
    }
}

impl ViewMaps {
    pub fn new() -> Self {
        Self {
            data: [0.0; VIEW_COUNT * VIEW_PIXELS],
        }
    }

    /// Both views, front then back.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }

    /// One view, row-major.
    pub fn view(&self, view: View) -> &[f32] {
        let i = view as usize * VIEW_PIXELS;
        &self.data[i..i + VIEW_PIXELS]
    }
}

/// Working memory of the renderer (about 20 KB).
#[derive(Debug)]
pub struct RenderScratch {
    strip: [f32; SUPERSAMPLE * FINE_SIZE],
    dirty: [bool; VIEW_SIZE],
    projected: HVec<(f32, f32, f32), MAX_CLOUD_POINTS>,
}

impl Default for RenderScratch {
    fn default() -> Self {
        Self::new()
    }
}

impl RenderScratch {
    pub fn new() -> Self {
        Self {
            strip: [0.0; SUPERSAMPLE * FINE_SIZE],
            dirty: [false; VIEW_SIZE],
            projected: HVec::new(),
        }
    }
}

/// What the renderer skipped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RenderStats {
    pub rendered: u32,
    /// Points with a non-finite coordinate.
    pub skipped_non_finite: u32,
    /// Points beyond [`MAX_CLOUD_POINTS`].
    pub skipped_overflow: u32,
}

/// Renders the front and back maps of `normalized` points into `out`.
pub fn render_views(
    normalized: &[Vec3],
    scratch: &mut RenderScratch,
    out: &mut ViewMaps,
) -> RenderStats {
    let mut stats = RenderStats::default();
    for view in View::ALL {
        scratch.projected.clear();
        for p in normalized {
            if !p.is_finite() {
                stats.skipped_non_finite += 1;
                continue;
            }
            if scratch.projected.push(view.project(*p)).is_err() {
                stats.skipped_overflow += 1;
            }
        }
        let base = view as usize * VIEW_PIXELS;
        render_one(scratch, &mut out.data[base..base + VIEW_PIXELS]);
    }
    stats.rendered = scratch.projected.len() as u32;
    stats.skipped_non_finite /= VIEW_COUNT as u32;
    stats.skipped_overflow /= VIEW_COUNT as u32;
    stats
}

fn render_one(scratch: &mut RenderScratch, out: &mut [f32]) {
    out.fill(0.0);
    let r = DISC_RADIUS_FINE_PX;
    let r2 = r * r;
    let last_col = (FINE_SIZE - 1) as f32;
    for band in 0..VIEW_SIZE {
        let row0 = band * SUPERSAMPLE;
        let band_top = row0 as f32;
        let band_bottom = (row0 + SUPERSAMPLE) as f32;
        let mut any = false;
        for &(u, v, value) in scratch.projected.iter() {
            if v + r + 1.0 < band_top || v - r - 1.0 > band_bottom {
                continue;
            }
            for dr in 0..SUPERSAMPLE {
                let dy = (row0 + dr) as f32 + 0.5 - v;
                let rem = r2 - dy * dy;
                if rem < 0.0 {
                    continue;
                }
                let half = math::sqrt(rem);
                // One column of slack each side; the exact test below decides.
                let lo = (math::floor(u - half - 0.5) - 1.0).max(0.0);
                let hi = (math::ceil(u + half - 0.5) + 1.0).min(last_col);
                if lo > hi {
                    continue;
                }
                let strip_row = &mut scratch.strip[dr * FINE_SIZE..(dr + 1) * FINE_SIZE];
                let (lo, hi) = (lo as usize, hi as usize);
                for (c, cell) in strip_row.iter_mut().enumerate().take(hi + 1).skip(lo) {
                    let dx = c as f32 + 0.5 - u;
                    if dx * dx + dy * dy <= r2 {
                        if value > *cell {
                            *cell = value;
                        }
                        scratch.dirty[c / SUPERSAMPLE] = true;
                        any = true;
                    }
                }
            }
        }
        if !any {
            continue;
        }
        let out_row = &mut out[band * VIEW_SIZE..(band + 1) * VIEW_SIZE];
        for (j, dirty) in scratch.dirty.iter_mut().enumerate() {
            if !*dirty {
                continue;
            }
            *dirty = false;
            let mut sum = 0.0f32;
            for dr in 0..SUPERSAMPLE {
                let cells = &mut scratch.strip
                    [dr * FINE_SIZE + j * SUPERSAMPLE..dr * FINE_SIZE + (j + 1) * SUPERSAMPLE];
                for cell in cells.iter_mut() {
                    sum += *cell;
                    *cell = 0.0;
                }
            }
            out_row[j] = sum / (SUPERSAMPLE * SUPERSAMPLE) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearer_point_wins_and_views_mirror() {
        // Two points at the same (x, y): the front view shows the larger z, the back view
        // the smaller z (as 1 - z).
        let pts = [Vec3::new(0.3, 0.5, 0.8), Vec3::new(0.3, 0.5, 0.2)];
        let mut scratch = RenderScratch::new();
        let mut out = ViewMaps::new();
        render_views(&pts, &mut scratch, &mut out);
        let centre_row = 80; // v = 400 -> row 80
        let front_col = 48; // u = 240 -> col 48
        let back_col = 112; // u = 800 * 0.7 = 560 -> col 112
        let f = out.view(View::Front)[centre_row * VIEW_SIZE + front_col];
        let b = out.view(View::Back)[centre_row * VIEW_SIZE + back_col];
        assert!((f - 0.8).abs() < 1e-6, "front {f}");
        assert!((b - 0.8).abs() < 1e-6, "back {b}");
        assert_eq!(out.view(View::Front)[0], 0.0);
    }

    #[test]
    fn non_finite_points_are_skipped() {
        let pts = [Vec3::new(f32::NAN, 0.5, 0.5), Vec3::new(0.5, 0.5, 0.5)];
        let mut scratch = RenderScratch::new();
        let mut out = ViewMaps::new();
        let s = render_views(&pts, &mut scratch, &mut out);
        assert_eq!(s.skipped_non_finite, 1);
        assert_eq!(s.rendered, 1);
        assert!(out.as_slice().iter().all(|v| v.is_finite()));
    }
}
