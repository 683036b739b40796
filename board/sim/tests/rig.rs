//! The simulated rig as a device: pulses, frame delivery, metadata, determinism.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::sync::Arc;

use democap_core::ports::{CameraSource, Error, ErrorKind, Trigger};
use democap_sim::{NoiseConfig, ProceduralWalk, RigConfig, SimError, SimRig};

fn rig(seed: u64) -> SimRig {
    let mut cfg = RigConfig::default_rig().unwrap();
    cfg.seed = seed;
    SimRig::new(cfg, Arc::new(ProceduralWalk::new(seed))).unwrap()
}

#[test]
fn one_frame_per_pulse() {
    let mut r = rig(1);
    let e = r.cameras[0].next_frame().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Timeout);
    assert_eq!(e, SimError::NoPulse { camera_id: 0 });
    r.trigger.fire().unwrap();
    assert!(r.cameras[0].next_frame().is_ok());
    assert!(
        r.cameras[0].next_frame().is_err(),
        "second frame for one pulse"
    );
    r.trigger.fire().unwrap();
    r.cameras[0].render_latest().unwrap();
    let f = r.cameras[0].next_frame().unwrap();
    assert_eq!(f.meta.frame_counter, 1000 + 1);
}

#[test]
fn metadata_follows_each_cameras_clock() {
    let mut r = rig(2);
    let mut last = [0u64; 4];
    for k in 0..30u64 {
        let pulse = r.trigger.fire().unwrap();
        for (i, cam) in r.cameras.iter_mut().enumerate() {
            let cfg = r.config.cameras[i].clone();
            let f = cam.next_frame().unwrap();
            assert_eq!(f.meta.camera_id, cfg.id);
            assert_eq!(f.meta.frame_counter, cfg.frame_counter_offset + k as u32);
            assert!(f.meta.arrival_nanos > pulse.time_nanos);
            // Device time = host time x (1 + drift) + offset, within the trigger jitter.
            let mid_host_micros = (pulse.time_nanos as f64 + 750_000.0) / 1000.0;
            let expect = mid_host_micros * (1.0 + cfg.clock_drift_ppm as f64 * 1e-6)
                + cfg.clock_offset_micros as f64;
            let got = f.meta.mid_exposure_device_micros as f64;
            assert!(
                (got - expect).abs() < 200.0,
                "camera {i}: {got} vs {expect}"
            );
            assert!(f.meta.mid_exposure_device_micros > last[i] || k == 0);
            last[i] = f.meta.mid_exposure_device_micros;
        }
    }
}

#[test]
fn same_seed_same_frames_other_seed_other_frames() {
    let (mut a, mut b, mut c) = (rig(3), rig(3), rig(4));
    for _ in 0..3 {
        a.trigger.fire().unwrap();
        b.trigger.fire().unwrap();
        c.trigger.fire().unwrap();
    }
    let fa = a.cameras[1].next_frame().unwrap();
    let fb = b.cameras[1].next_frame().unwrap();
    let fc = c.cameras[1].next_frame().unwrap();
    assert_eq!(fa.ir.pixels(), fb.ir.pixels());
    assert_eq!(fa.depth.pixels(), fb.depth.pixels());
    assert_ne!(fa.ir.pixels(), fc.ir.pixels());
}

#[test]
fn frames_look_like_a_d415_with_markers() {
    let mut cfg = RigConfig::default_rig().unwrap();
    cfg.noise = NoiseConfig::off();
    let mut r = SimRig::new(cfg, Arc::new(ProceduralWalk::new(5))).unwrap();
    r.trigger.fire().unwrap();
    r.cameras[0].render_latest().unwrap();
    let drawn = r.cameras[0].truth().drawn.iter().filter(|d| **d).count();
    let f = r.cameras[0].next_frame().unwrap();
    assert_eq!((f.ir.size().width(), f.ir.size().height()), (848, 480));
    let saturated = f.ir.pixels().iter().filter(|p| **p == 255).count();
    let valid_depth = f.depth.pixels().iter().filter(|d| **d != 0).count();
    assert!(drawn > 15, "{drawn} markers drawn");
    // Each drawn marker saturates a few pixels, and nothing else does.
    assert!(
        saturated >= drawn * 3 && saturated <= drawn * 80,
        "{saturated} saturated"
    );
    // Floor and body give depth over much of the image; the rest is out of range.
    assert!(
        valid_depth > 848 * 480 / 3,
        "{valid_depth} valid depth pixels"
    );
    let max_depth = f.depth.pixels().iter().copied().max().unwrap();
    assert!(max_depth <= 4000);
}
