//! Golden vectors: clouds with their T_N and rendered views, and heatmaps with their decoded
//! keypoints, written as `.npy` plus an `index.json`, so the training code proves (without
//! Rust) that it builds the same input tensor and decodes the same output as the firmware.
//!
//! `cargo run -p democap-tools --bin democap-golden` rewrites `tests/golden/`; a test
//! regenerates the set in memory and fails when the committed files differ.

use democap_core::body::{KEYPOINT_COUNT, MARKER_COUNT};
use democap_core::decode::{HEATMAP_CELLS, HEATMAP_SIZE, Keypoint, decode_com3d};
use democap_core::fuse::MAX_CLOUD_POINTS;
use democap_core::normalize::{Normalization, NormalizationConfig, Scaling};
use democap_core::render::{
    DISC_RADIUS_FINE_PX, RenderScratch, SUPERSAMPLE, VIEW_COUNT, VIEW_SIZE, ViewMaps, render_views,
};
use democap_sim::body::{BodyPose, MarkerState, markers};
use democap_sim::motion::{MotionSource, ProceduralWalk, StandingPose};
use democap_sim::rng::Rng;
use glam::Vec3;
use serde_json::json;

use crate::npy;

/// Where the committed golden set lives, relative to the workspace root.
pub const GOLDEN_DIR: &str = "tests/golden";

/// One file of the set.
#[derive(Debug)]
pub struct GoldenFile {
    pub name: String,
    pub bytes: Vec<u8>,
}

fn body_markers(motion: &dyn MotionSource, time_nanos: u64) -> Vec<Vec3> {
    let mut pose = BodyPose::default();
    motion.sample(time_nanos, &mut pose);
    let mut m = [MarkerState::default(); MARKER_COUNT];
    markers(&pose, &mut m);
    m.iter().map(|s| s.position_mm).collect()
}

/// The clouds: (name, scaling, points in world mm).
fn clouds() -> Vec<(&'static str, Scaling, Vec<Vec3>)> {
    let walk = ProceduralWalk::new(1);
    let clean = body_markers(&walk, 500_000_000);
    let mut rng = Rng::new(2024);
    // Like a raw cloud: each marker seen 1-3 times with depth-like noise, and ghosts.
    let mut noisy = Vec::new();
    for p in &clean {
        if rng.chance(0.1) {
            continue;
        }
        for _ in 0..1 + rng.below(3) {
            noisy.push(*p + Vec3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * 20.0);
        }
    }
    for _ in 0..4 {
        noisy.push(Vec3::new(
            rng.range(-1800.0, 1800.0),
            rng.range(0.0, 30.0),
            rng.range(-1800.0, 1800.0),
        ));
    }
    let tpose = body_markers(
        &StandingPose {
            position_mm: Vec3::new(300.0, 0.0, -200.0),
            yaw: 0.7,
            arms_abduct: 1.5,
        },
        0,
    );
    let full: Vec<Vec3> = (0..MAX_CLOUD_POINTS)
        .map(|_| {
            Vec3::new(
                rng.range(-1500.0, 1500.0),
                rng.range(0.0, 2000.0),
                rng.range(-1500.0, 1500.0),
            )
        })
        .collect();
    vec![
        ("body_clean", Scaling::PerAxis, clean.clone()),
        ("body_noisy", Scaling::PerAxis, noisy),
        ("tpose", Scaling::PerAxis, tpose),
        (
            "single_point",
            Scaling::PerAxis,
            vec![Vec3::new(10.0, 1000.0, -5.0)],
        ),
        ("full_capacity", Scaling::PerAxis, full),
        ("body_clean_uniform", Scaling::Uniform, clean),
    ]
}

fn flat(v: &[Vec3]) -> Vec<f32> {
    v.iter().flat_map(|p| p.to_array()).collect()
}

fn file(name: String, shape: &[usize], data: &[f32]) -> Result<GoldenFile, String> {
    Ok(GoldenFile {
        bytes: npy::encode_f32(shape, data).map_err(|e| format!("{name}: {e}"))?,
        name,
    })
}

/// Heatmaps that look like a network's: a Gaussian bump per keypoint and view at a seeded
/// place, on a noisy floor.
fn heatmaps(rng: &mut Rng) -> Vec<f32> {
    let mut h = vec![0.0f32; VIEW_COUNT * KEYPOINT_COUNT * HEATMAP_CELLS];
    for map in h.chunks_exact_mut(HEATMAP_CELLS) {
        let cx = rng.range(2.0, 38.0);
        let cy = rng.range(2.0, 38.0);
        let sigma = rng.range(0.8, 3.0);
        let peak = rng.range(2.0, 12.0);
        let floor = rng.range(0.1, 0.9);
        for (j, v) in map.iter_mut().enumerate() {
            let dx = (j % HEATMAP_SIZE) as f32 - cx;
            let dy = (j / HEATMAP_SIZE) as f32 - cy;
            *v = floor
                + peak * (-(dx * dx + dy * dy) / (2.0 * sigma * sigma)).exp()
                + 0.05 * rng.gaussian();
        }
    }
    h
}

/// The whole golden set, deterministic.
pub fn build() -> Result<Vec<GoldenFile>, String> {
    let mut files = Vec::new();
    let mut cloud_index = Vec::new();
    let mut scratch = RenderScratch::new();
    let mut views = Box::new(ViewMaps::new());
    let base = NormalizationConfig::default();
    let mut decode_norm = None;
    for (name, scaling, points) in clouds() {
        let config = NormalizationConfig { scaling, ..base };
        let n = Normalization::from_points(points.iter().copied(), &config)
            .map_err(|e| format!("{name}: {e}"))?;
        let normalized: Vec<Vec3> = points.iter().map(|p| n.normalize(*p)).collect();
        render_views(&normalized, &mut scratch, &mut views);
        let points_file = format!("{name}_points_mm.npy");
        let norm_file = format!("{name}_normalization.npy");
        let views_file = format!("{name}_views.npy");
        files.push(file(
            points_file.clone(),
            &[points.len(), 3],
            &flat(&points),
        )?);
        files.push(file(
            norm_file.clone(),
            &[2, 3],
            &flat(&[n.scale, n.offset]),
        )?);
        files.push(file(
            views_file.clone(),
            &[VIEW_COUNT, VIEW_SIZE, VIEW_SIZE],
            views.as_slice(),
        )?);
        cloud_index.push(json!({
            "name": name,
            "scaling": match scaling { Scaling::PerAxis => "per_axis", Scaling::Uniform => "uniform" },
            "points_mm": points_file,
            "normalization": norm_file,
            "views": views_file,
        }));
        if name == "body_noisy" {
            decode_norm = Some(n);
        }
    }
    let n = decode_norm.ok_or("body_noisy case missing")?;
    let mut rng = Rng::new(77);
    let h = heatmaps(&mut rng);
    let mut kps = [Keypoint::default(); KEYPOINT_COUNT];
    decode_com3d(&h, &n, &mut kps).map_err(|e| format!("decode: {e}"))?;
    let normalized: Vec<f32> = kps
        .iter()
        .flat_map(|k| [k.normalized.x, k.normalized.y, k.normalized.z, k.confidence])
        .collect();
    let mm: Vec<f32> = kps
        .iter()
        .flat_map(|k| k.position_world_mm.to_array())
        .collect();
    files.push(file(
        "decode_heatmaps.npy".into(),
        &[VIEW_COUNT, KEYPOINT_COUNT, HEATMAP_SIZE, HEATMAP_SIZE],
        &h,
    )?);
    files.push(file(
        "decode_normalization.npy".into(),
        &[2, 3],
        &flat(&[n.scale, n.offset]),
    )?);
    files.push(file(
        "decode_keypoints.npy".into(),
        &[KEYPOINT_COUNT, 4],
        &normalized,
    )?);
    files.push(file(
        "decode_keypoints_mm.npy".into(),
        &[KEYPOINT_COUNT, 3],
        &mm,
    )?);
    let index = json!({
        "format": 1,
        "generator": "cargo run -p democap-tools --bin democap-golden",
        "conventions": {
            "world": "right-handed, millimetres, Y up, origin on the floor at the volume centre",
            "normalization": "normalized = world_mm * scale + offset, per axis (file rows: scale, offset); \
                per_axis: scale = (1 - 2 margin) / max(extent, min_extent_mm), uniform: one scale from the largest extent; \
                offset = 0.5 - centre * scale, centre = (min + max) / 2; float32 throughout",
            "views": "[view, row, col]; view 0 front: u = 800 x, v = 800 (1 - y), value z; view 1 back: u = 800 (1 - x), value 1 - z; \
                values clamped to [0, 1]; fine pixel (c, r) covered when (c + 0.5 - u)^2 + (r + 0.5 - v)^2 <= radius^2; \
                nearest (largest value) wins, background 0; output = sum of the 5x5 fine pixels row by row, then / 25",
            "decode": "heatmaps [view, keypoint, row, col] raw logits; z = mean(H); softmax p over the grid (shifted by its max); \
                x = sum p (col + 0.5) / 40; y = 1 - sum p (row + 0.5) / 40; confidence = max p; \
                fused x = (x_f + 1 - x_b) / 2, y = (y_f + y_b) / 2, z = (z_f + 1 - z_b) / 2, confidence = min; \
                keypoints file rows: x, y, z, confidence (normalized); keypoints_mm: (fused - offset) / scale",
        },
        "normalization": { "margin": base.margin, "min_extent_mm": base.min_extent_mm },
        "render": {
            "view_size": VIEW_SIZE,
            "supersample": SUPERSAMPLE,
            "disc_radius_fine_px": DISC_RADIUS_FINE_PX,
        },
        "clouds": cloud_index,
        "decode": {
            "keypoints": KEYPOINT_COUNT,
            "heatmap_size": HEATMAP_SIZE,
            "heatmaps": "decode_heatmaps.npy",
            "normalization": "decode_normalization.npy",
            "expected": "decode_keypoints.npy",
            "expected_mm": "decode_keypoints_mm.npy",
        },
    });
    let text = serde_json::to_string_pretty(&index).map_err(|e| format!("index: {e}"))?;
    files.push(GoldenFile {
        name: "index.json".into(),
        bytes: (text + "\n").into_bytes(),
    });
    Ok(files)
}
