//! The core's strip renderer against the straightforward 800x800 definition.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::sync::Arc;

use democap_core::fuse::MAX_CLOUD_POINTS;
use democap_core::render::{RenderScratch, ViewMaps, render_views};
use democap_sim::rng::Rng;
use democap_sim::{NoiseConfig, ProceduralWalk};
use democap_tests::reference::render_views_800;
use democap_tests::{pipeline, rig, step};
use glam::Vec3;

fn assert_same(points: &[Vec3], what: &str) {
    let mut scratch = RenderScratch::new();
    let mut out = ViewMaps::new();
    render_views(points, &mut scratch, &mut out);
    let expect = render_views_800(&points[..points.len().min(MAX_CLOUD_POINTS)]);
    let worst = out
        .as_slice()
        .iter()
        .zip(&expect)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert_eq!(worst, 0.0, "{what}: max abs difference {worst}");
    assert!(expect.iter().any(|v| *v > 0.0), "{what}: nothing rendered");
}

#[test]
fn random_clouds_render_bit_identically() {
    let mut rng = Rng::new(42);
    for n in [1usize, 53, 120, 256, 300] {
        let mut pts: Vec<Vec3> = (0..n)
            .map(|_| Vec3::new(rng.uniform(), rng.uniform(), rng.uniform()) * 0.8 + 0.1)
            .collect();
        // Border, overlapping and sub-pixel cases.
        pts.insert(0, Vec3::new(0.0, 1.0, 0.5));
        pts.insert(1, Vec3::new(1.0, 0.0, 0.2));
        pts.insert(2, Vec3::new(0.5003, 0.5, 0.3));
        pts.insert(3, Vec3::new(0.5, 0.5, 0.7));
        pts.insert(4, Vec3::new(-0.01, 0.5, 1.5)); // outside the cube: clipped, clamped
        assert_same(&pts, &format!("{n} random points"));
    }
}

#[test]
fn simulated_clouds_render_bit_identically() {
    let mut r = rig(NoiseConfig::default(), 8, Arc::new(ProceduralWalk::new(8)));
    let mut p = pipeline(&r);
    for i in 0..3 {
        for _ in 0..10 {
            step(&mut r, &mut p);
        }
        let n = p.normalization().unwrap();
        let pts: Vec<Vec3> = p
            .cloud()
            .points()
            .iter()
            .map(|q| n.normalize(q.position_world_mm))
            .collect();
        assert_same(&pts, &format!("simulated frame set {i}"));
        let mut scratch = RenderScratch::new();
        let mut direct = ViewMaps::new();
        render_views(&pts, &mut scratch, &mut direct);
        assert_eq!(
            direct.as_slice(),
            p.views().as_slice(),
            "pipeline views differ"
        );
    }
}
