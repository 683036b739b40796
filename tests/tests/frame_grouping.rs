//! Frame grouping on the simulated rig's timing: per-camera clock offsets, drift and trigger
//! jitter; a camera that free-runs is reported and resynchronized without a restart.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::sync::Arc;

use democap_core::ports::{CameraSource, Trigger};
use democap_core::sync::{Assignment, FrameGrouper, SyncState};
use democap_sim::{NoiseConfig, ProceduralWalk};
use democap_tests::rig;

#[test]
fn every_frame_finds_its_pulse_and_drift_is_measured() {
    let mut r = rig(NoiseConfig::default(), 4, Arc::new(ProceduralWalk::new(4)));
    let mut g = FrameGrouper::new(r.config.frame_rate_hz);
    let mut free_run_offset = 0i64;
    let (mut matched, mut wrong, mut unmatched) = (0, 0, 0);
    let mut resync_seen = false;
    for k in 0..300u64 {
        let pulse = r.trigger.fire().unwrap();
        g.pulse(pulse);
        for slot in 0..r.cameras.len() {
            let mut meta = r.cameras[slot].next_frame().unwrap().meta;
            // Camera 2 misses pulses from frame 120 to 160 and free-runs: its exposures slip
            // by 2 ms per frame.
            if slot == 2 && (120..160).contains(&k) {
                free_run_offset += 2_000;
                meta.mid_exposure_device_micros =
                    (meta.mid_exposure_device_micros as i64 + free_run_offset) as u64;
            }
            if slot == 2 && k == 160 {
                free_run_offset = 0;
            }
            match g.assign(slot, &meta) {
                Assignment::Pulse { index, .. } if index == pulse.index => matched += 1,
                Assignment::Pulse { .. } => wrong += 1,
                Assignment::Unmatched => unmatched += 1,
            }
        }
        if g.health(2).unwrap().resyncs > 0 {
            resync_seen = true;
        }
    }
    println!("matched {matched}, wrong {wrong}, unmatched {unmatched}");
    assert_eq!(wrong, 0, "a frame went to the wrong pulse");
    // Only camera 2's free-running frames stay unmatched (a few at each slip).
    assert!(unmatched <= 40, "{unmatched} unmatched");
    assert!(resync_seen, "the free-running camera was never reported");
    let h2 = g.health(2).unwrap();
    assert_eq!(h2.state, SyncState::Synced, "camera 2 relearned its clock");
    for (slot, cam) in r.config.cameras.iter().enumerate() {
        let h = g.health(slot).unwrap();
        if slot != 2 {
            assert_eq!(h.resyncs, 0, "camera {slot} resynced without cause");
        }
        assert!(
            (h.drift_ppm - cam.clock_drift_ppm as f64).abs() < 5.0,
            "camera {slot}: drift {:.1} ppm, configured {}",
            h.drift_ppm,
            cam.clock_drift_ppm
        );
        assert!(
            h.last_error_nanos.abs() < 200_000,
            "camera {slot}: {}",
            h.last_error_nanos
        );
    }
}
