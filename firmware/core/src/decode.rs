//! CoM3D decoding and dual-view fusion (paper Sect. 4.2, Eq. 4-7).
//!
//! Input: raw heatmaps [view][keypoint][row][col] with 2 views (front, back) of 40x40.
//! Per view and keypoint:
//! - z = mean of the raw heatmap over the grid (zMean, Eq. 5);
//! - a softmax over the grid (shifted by its maximum, so any finite input is stable), then
//!   the expected position: x = E[col + 0.5] / 40, y = 1 - E[row + 0.5] / 40 (Eq. 4, 6; the
//!   pixel-centre and Y-up conventions of [`crate::render`]);
//! - confidence: the softmax probability of the peak cell.
//!
//! Fusion (Eq. 7): x = (x_f + 1 - x_b) / 2, y = (y_f + y_b) / 2, z = (z_f + 1 - z_b) / 2;
//! the fused confidence is the smaller of the two. The inverse T_N then gives millimetres.

use core::fmt;

use glam::Vec3;

use crate::math;
use crate::normalize::Normalization;
use crate::render::VIEW_COUNT;

/// Heatmap side in cells.
pub const HEATMAP_SIZE: usize = 40;
/// Cells per heatmap.
pub const HEATMAP_CELLS: usize = HEATMAP_SIZE * HEATMAP_SIZE;

/// One decoded keypoint.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Keypoint {
    /// Fused position in the normalized cube.
    pub normalized: Vec3,
    /// The same in the world frame (mm), through the inverse T_N.
    pub position_world_mm: Vec3,
    /// min over the two views of the peak softmax probability, in (0, 1].
    pub confidence: f32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// The heatmap slice does not hold 2 x keypoints x 40 x 40 values.
    Length { expected: usize, actual: usize },
    /// A heatmap holds a NaN or an infinity (a broken model output).
    NonFinite { view: u8, keypoint: u16 },
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Length { expected, actual } => write!(
                f,
                "heatmaps hold {actual} values, 2 views x keypoints x 40 x 40 needs {expected}"
            ),
            Self::NonFinite { view, keypoint } => write!(
                f,
                "heatmap of keypoint {keypoint} in view {view} has a non-finite value"
            ),
        }
    }
}

const LANES: usize = 8;

/// Cell centres (col + 0.5, row + 0.5) of the 40x40 grid, row-major.
const fn centres(column: bool) -> [f32; HEATMAP_CELLS] {
    let mut t = [0.0f32; HEATMAP_CELLS];
    let mut j = 0;
    while j < HEATMAP_CELLS {
        let k = if column {
            j % HEATMAP_SIZE
        } else {
            j / HEATMAP_SIZE
        };
        t[j] = k as f32 + 0.5;
        j += 1;
    }
    t
}

static COL_CENTRES: [f32; HEATMAP_CELLS] = centres(true);
static ROW_CENTRES: [f32; HEATMAP_CELLS] = centres(false);

fn lane_sum(a: [f32; LANES]) -> f32 {
    ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]))
}

/// Position (x, y, z) and peak probability of one view's heatmap; `None` when it holds a
/// non-finite value (or values whose sum overflows). Sums run in 8 interleaved lanes so
/// the compiler vectorizes them.
pub fn decode_heatmap(h: &[f32]) -> Option<(Vec3, f32)> {
    let h: &[f32; HEATMAP_CELLS] = h.try_into().ok()?;
    let mut max = [f32::NEG_INFINITY; LANES];
    let mut raw = [0.0f32; LANES];
    for chunk in h.chunks_exact(LANES) {
        for l in 0..LANES {
            max[l] = max[l].max(chunk[l]);
            raw[l] += chunk[l];
        }
    }
    let max = max.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let sum_raw = lane_sum(raw);
    // A NaN or an infinity anywhere makes the sum non-finite.
    if !(sum_raw.is_finite() && max.is_finite()) {
        return None;
    }
    let mut sum = [0.0f32; LANES];
    let mut sum_col = [0.0f32; LANES];
    let mut sum_row = [0.0f32; LANES];
    for ((chunk, cols), rows) in h
        .chunks_exact(LANES)
        .zip(COL_CENTRES.chunks_exact(LANES))
        .zip(ROW_CENTRES.chunks_exact(LANES))
    {
        for l in 0..LANES {
            let e = math::exp_fast(chunk[l] - max);
            sum[l] += e;
            sum_col[l] += e * cols[l];
            sum_row[l] += e * rows[l];
        }
    }
    let (sum, sum_col, sum_row) = (lane_sum(sum), lane_sum(sum_col), lane_sum(sum_row));
    let n = HEATMAP_SIZE as f32;
    let x = sum_col / sum / n;
    let y = 1.0 - sum_row / sum / n;
    let z = sum_raw / HEATMAP_CELLS as f32;
    Some((Vec3::new(x, y, z), 1.0 / sum))
}

/// Decodes `out.len()` keypoints from `heatmaps` and maps them to millimetres with `norm`.
pub fn decode_com3d(
    heatmaps: &[f32],
    norm: &Normalization,
    out: &mut [Keypoint],
) -> Result<(), DecodeError> {
    let k = out.len();
    let expected = VIEW_COUNT * k * HEATMAP_CELLS;
    if heatmaps.len() != expected {
        return Err(DecodeError::Length {
            expected,
            actual: heatmaps.len(),
        });
    }
    let (front, back) = heatmaps.split_at(k * HEATMAP_CELLS);
    for (i, kp) in out.iter_mut().enumerate() {
        let cells = i * HEATMAP_CELLS..(i + 1) * HEATMAP_CELLS;
        let (f, cf) = decode_heatmap(&front[cells.clone()]).ok_or(DecodeError::NonFinite {
            view: 0,
            keypoint: i as u16,
        })?;
        let (b, cb) = decode_heatmap(&back[cells]).ok_or(DecodeError::NonFinite {
            view: 1,
            keypoint: i as u16,
        })?;
        let fused = Vec3::new(
            (f.x + 1.0 - b.x) * 0.5,
            (f.y + b.y) * 0.5,
            (f.z + 1.0 - b.z) * 0.5,
        );
        *kp = Keypoint {
            normalized: fused,
            position_world_mm: norm.denormalize(fused),
            confidence: cf.min(cb),
        };
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec;
    use std::vec::Vec;

    /// A heatmap whose softmax is a sharp peak at (col, row) and whose mean is `z`.
    fn peaked(col: usize, row: usize, z: f32) -> Vec<f32> {
        let mut h = vec![0.0f32; HEATMAP_CELLS];
        h[row * HEATMAP_SIZE + col] = 60.0;
        let mean = 60.0 / HEATMAP_CELLS as f32;
        h.iter_mut().for_each(|v| *v += z - mean);
        h
    }

    fn identity() -> Normalization {
        Normalization {
            scale: Vec3::ONE,
            offset: Vec3::ZERO,
        }
    }

    #[test]
    fn sharp_peaks_decode_to_cell_centres_and_fuse() {
        // Front sees the point at col 10, row 30 with z 0.7; the back view mirrors x and z.
        let mut h = peaked(10, 30, 0.7);
        h.extend(peaked(HEATMAP_SIZE - 1 - 10, 30, 0.3));
        let mut out = [Keypoint::default(); 1];
        decode_com3d(&h, &identity(), &mut out).unwrap();
        let p = out[0].normalized;
        assert!((p.x - 10.5 / 40.0).abs() < 1e-5, "{p}");
        assert!((p.y - (1.0 - 30.5 / 40.0)).abs() < 1e-5, "{p}");
        assert!((p.z - 0.7).abs() < 1e-5, "{p}");
        assert!(out[0].confidence > 0.99);
    }

    #[test]
    fn uniform_heatmap_decodes_to_the_centre_with_low_confidence() {
        let h = vec![0.25f32; 2 * HEATMAP_CELLS];
        let mut out = [Keypoint::default(); 1];
        decode_com3d(&h, &identity(), &mut out).unwrap();
        let p = out[0].normalized;
        assert!((p - Vec3::new(0.5, 0.5, 0.5)).length() < 1e-5, "{p}");
        assert!((out[0].confidence - 1.0 / HEATMAP_CELLS as f32).abs() < 1e-7);
    }

    #[test]
    fn huge_logits_are_stable() {
        let mut h = peaked(5, 5, 0.0);
        h.iter_mut().for_each(|v| *v *= 1000.0);
        h.extend(h.clone());
        let mut out = [Keypoint::default(); 1];
        decode_com3d(&h, &identity(), &mut out).unwrap();
        assert!(out[0].normalized.is_finite());
    }

    #[test]
    fn denormalizes_with_the_inverse() {
        let norm = Normalization {
            scale: Vec3::splat(0.001),
            offset: Vec3::new(0.5, 0.0, 0.5),
        };
        let h = vec![0.5f32; 2 * HEATMAP_CELLS];
        let mut out = [Keypoint::default(); 1];
        decode_com3d(&h, &norm, &mut out).unwrap();
        let mm = out[0].position_world_mm;
        assert!((mm - Vec3::new(0.0, 500.0, 0.0)).length() < 0.05, "{mm}");
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut out = [Keypoint::default(); 2];
        assert_eq!(
            decode_com3d(&[0.0; 10], &identity(), &mut out),
            Err(DecodeError::Length {
                expected: 2 * 2 * HEATMAP_CELLS,
                actual: 10
            })
        );
        let mut h = vec![0.0f32; 4 * HEATMAP_CELLS];
        h[3 * HEATMAP_CELLS + 7] = f32::NAN;
        assert_eq!(
            decode_com3d(&h, &identity(), &mut out),
            Err(DecodeError::NonFinite {
                view: 1,
                keypoint: 1
            })
        );
    }
}
