//! The simulator's noise defaults against the paper's number: a single D415's 3D error on a
//! marker at 1.5 m is about 30 mm (DeMoCap, Sect. 3.3). This is how docs/simulator.md's
//! calibration claim is checked.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::sync::Arc;

use democap_core::detect::Observations;
use democap_core::pipeline::{CameraInput, CloudPipeline, PipelineConfig};
use democap_core::ports::{CameraSource, Trigger};
use democap_sim::{NoiseConfig, RigConfig, SimRig, StandingPose};
use democap_tests::percentile;

/// One camera 1.5 m in front of a standing body's sternum, landscape, level.
fn one_camera_rig(noise: NoiseConfig, seed: u64) -> SimRig {
    let mut cfg = RigConfig::default_rig().unwrap();
    cfg.cameras.truncate(1);
    cfg.cameras[0].position_mm = [0.0, 1250.0, 1632.0];
    cfg.cameras[0].look_at_mm = [0.0, 1250.0, 0.0];
    cfg.cameras[0].roll_deg = 90.0;
    cfg.noise = noise;
    cfg.seed = seed;
    let body = StandingPose {
        position_mm: glam::Vec3::ZERO,
        yaw: 0.0,
        arms_abduct: 0.3,
    };
    SimRig::new(cfg, Arc::new(body)).unwrap()
}

/// Errors (mm) of single-camera observations whose true depth is 1.4-1.6 m.
fn errors_near_1500mm(noise: NoiseConfig, frames: usize) -> Vec<f32> {
    let mut r = one_camera_rig(noise, 77);
    let mut p = Box::new(CloudPipeline::new(PipelineConfig::default(), r.volume));
    let model = r.camera_models()[0];
    let mut errors = Vec::new();
    for _ in 0..frames {
        r.trigger.fire().unwrap();
        let f = r.cameras[0].next_frame().unwrap();
        let input = [CameraInput {
            camera: &model,
            ir: f.ir,
            depth: f.depth,
        }];
        p.process(&input);
        let truth = r.cameras[0].truth().markers_world_mm;
        let cam = model.position_world_mm();
        let obs: &Observations = p.observations();
        for o in obs.as_slice() {
            let (nearest, d) = truth
                .iter()
                .map(|t| (*t, t.distance(o.position_world_mm)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            let depth = (nearest - cam).length();
            if (1400.0..1600.0).contains(&depth) && d < 200.0 {
                errors.push(d);
            }
        }
    }
    errors
}

#[test]
fn single_camera_error_at_1_5m_is_about_30mm() {
    let mut e = errors_near_1500mm(NoiseConfig::default(), 200);
    assert!(e.len() > 500, "only {} observations near 1.5 m", e.len());
    let mean = e.iter().sum::<f32>() / e.len() as f32;
    let median = percentile(&mut e, 50.0);
    println!(
        "single camera at 1.5 m: mean 3D error {mean:.1} mm, median {median:.1} mm over {} observations",
        e.len()
    );
    assert!((25.0..=35.0).contains(&mean), "mean {mean} mm");
}

#[test]
fn without_noise_the_single_camera_error_is_sub_millimetre() {
    let e = errors_near_1500mm(NoiseConfig::off(), 5);
    assert!(!e.is_empty());
    let worst = e.iter().copied().fold(0.0f32, f32::max);
    assert!(worst < 1.0, "worst {worst} mm");
}
