//! Straightforward reference implementations the core's optimized stages are checked and
//! benchmarked against.

use democap_core::render::{FINE_SIZE, SUPERSAMPLE, VIEW_COUNT, VIEW_PIXELS, VIEW_SIZE, View};
use glam::Vec3;

/// The rendering definition done the obvious way: a full 800x800 image per view with
/// discs of radius 10 (nearest wins), then 5x5 block means summed row by row.
pub fn render_views_800(points: &[Vec3]) -> Vec<f32> {
    let n = FINE_SIZE;
    let mut result = vec![0.0f32; VIEW_COUNT * VIEW_PIXELS];
    let mut fine = vec![0.0f32; n * n];
    for (vi, view) in View::ALL.iter().enumerate() {
        fine.fill(0.0);
        for p in points.iter().filter(|p| p.is_finite()) {
            let (u, v, value) = view.project(*p);
            for row in 0..n {
                for col in 0..n {
                    let dx = col as f32 + 0.5 - u;
                    let dy = row as f32 + 0.5 - v;
                    if dx * dx + dy * dy <= 10.0 * 10.0 && value > fine[row * n + col] {
                        fine[row * n + col] = value;
                    }
                }
            }
        }
        for i in 0..VIEW_SIZE {
            for j in 0..VIEW_SIZE {
                let mut sum = 0.0f32;
                for dr in 0..SUPERSAMPLE {
                    for dc in 0..SUPERSAMPLE {
                        sum += fine[(SUPERSAMPLE * i + dr) * n + SUPERSAMPLE * j + dc];
                    }
                }
                result[vi * VIEW_PIXELS + i * VIEW_SIZE + j] = sum / 25.0;
            }
        }
    }
    result
}
