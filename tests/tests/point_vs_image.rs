//! The point-level simulator (training data) agrees statistically with the image-level rig
//! plus the real detector on the same frames: observations per frame, the error
//! distribution of observations, and outliers per frame.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::sync::Arc;

use democap_core::body::MARKER_COUNT;
use democap_core::detect::Observations;
use democap_sim::body::{BodyPose, MarkerState, markers};
use democap_sim::points::PointSim;
use democap_sim::{MotionSource, NoiseConfig, ProceduralWalk};
use democap_tests::{percentile, pipeline, rig, step};
use glam::Vec3;

struct Stats {
    observations_per_frame: f32,
    median_mm: f32,
    p90_mm: f32,
    outliers_per_frame: f32,
}

fn stats(per_frame: &[(Vec<Vec3>, [Vec3; MARKER_COUNT])]) -> Stats {
    let mut errors = Vec::new();
    let mut outliers = 0usize;
    let mut count = 0usize;
    for (obs, truth) in per_frame {
        for o in obs {
            let d = truth
                .iter()
                .map(|t| t.distance(*o))
                .fold(f32::INFINITY, f32::min);
            count += 1;
            if d > 150.0 {
                outliers += 1;
            } else {
                errors.push(d);
            }
        }
    }
    let n = per_frame.len() as f32;
    Stats {
        observations_per_frame: count as f32 / n,
        median_mm: percentile(&mut errors, 50.0),
        p90_mm: percentile(&mut errors, 90.0),
        outliers_per_frame: outliers as f32 / n,
    }
}

#[test]
fn point_level_matches_image_level() {
    let frames = 120;
    let motion = Arc::new(ProceduralWalk::new(13));
    let mut r = rig(NoiseConfig::default(), 13, motion.clone());
    let mut p = pipeline(&r);
    let mut image = Vec::new();
    let mut point = Vec::new();
    let mut sim = PointSim::new(&r.config, 99).unwrap();
    let mut obs = Observations::new();
    let exposure_half_nanos = r.config.noise.exposure_micros as u64 * 500;
    for k in 0..frames {
        step(&mut r, &mut p);
        let truth = r.cameras[0].truth().markers_world_mm;
        image.push((
            p.observations()
                .as_slice()
                .iter()
                .map(|o| o.position_world_mm)
                .collect(),
            truth,
        ));
        let mut pose = BodyPose::default();
        motion.sample(
            r.trigger.pulse_time_nanos(k) + exposure_half_nanos,
            &mut pose,
        );
        let mut m = [MarkerState::default(); MARKER_COUNT];
        markers(&pose, &mut m);
        obs.clear();
        sim.observe(&pose, 0xff, &mut obs);
        point.push((
            obs.as_slice().iter().map(|o| o.position_world_mm).collect(),
            m.map(|s| s.position_mm),
        ));
    }
    let a = stats(&image);
    let b = stats(&point);
    println!(
        "image-level: {:.1} obs/frame, error median {:.1} mm, p90 {:.1} mm, {:.2} outliers/frame",
        a.observations_per_frame, a.median_mm, a.p90_mm, a.outliers_per_frame
    );
    println!(
        "point-level: {:.1} obs/frame, error median {:.1} mm, p90 {:.1} mm, {:.2} outliers/frame",
        b.observations_per_frame, b.median_mm, b.p90_mm, b.outliers_per_frame
    );
    let rel = |x: f32, y: f32| (x - y).abs() / y;
    assert!(
        rel(b.observations_per_frame, a.observations_per_frame) < 0.05,
        "observations per frame differ by more than 5%"
    );
    assert!(
        rel(b.median_mm, a.median_mm) < 0.10,
        "median error differs by more than 10%"
    );
    assert!(
        rel(b.p90_mm, a.p90_mm) < 0.10,
        "p90 error differs by more than 10%"
    );
    assert!(
        (b.outliers_per_frame - a.outliers_per_frame).abs() < 1.5,
        "outliers per frame differ by 1.5 or more"
    );
}

#[test]
fn dropping_a_camera_drops_its_observations() {
    let cfg = democap_sim::RigConfig::default_rig().unwrap();
    let mut sim = PointSim::new(&cfg, 1).unwrap();
    let mut pose = BodyPose::default();
    ProceduralWalk::new(2).sample(0, &mut pose);
    let mut obs = Observations::new();
    sim.observe(&pose, 0b1011, &mut obs);
    assert!(!obs.is_empty());
    assert!(obs.as_slice().iter().all(|o| o.camera_id != 2));
}
