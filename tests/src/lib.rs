//! Shared helpers of democap's end-to-end tests and benchmarks: run the simulated rig
//! through the core's pipeline and score the result.
#![allow(
    clippy::panic,
    reason = "test support: a panic here is a failed test, with its message"
)]

pub mod calib;
pub mod reference;

use std::sync::Arc;

use democap_core::body::MARKER_COUNT;
use democap_core::pipeline::{CameraOutcome, CloudPipeline, FrameSetStats, PipelineConfig};
use democap_core::ports::Trigger;
use democap_sim::eval::{CloudMatch, match_cloud};
use democap_sim::{MotionSource, NoiseConfig, RigConfig, SimRig};
use glam::Vec3;

/// The shipped int8 model, by path: for the in-process runs that must exercise it whatever
/// `--model auto` would choose on the host.
pub const INT8_MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../model/democap-int8.onnx");

/// The shipped fp32 model, by path: what `--model auto` runs instead where tract's int8
/// kernel is slow on the host.
pub const FP32_MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../model/democap-fp32.onnx");

/// The default rig with the given noise and seed.
pub fn rig(noise: NoiseConfig, seed: u64, motion: Arc<dyn MotionSource>) -> SimRig {
    let mut cfg = match RigConfig::default_rig() {
        Ok(c) => c,
        Err(e) => panic!("default rig: {e}"),
    };
    cfg.noise = noise;
    cfg.seed = seed;
    match SimRig::new(cfg, motion) {
        Ok(r) => r,
        Err(e) => panic!("rig: {e}"),
    }
}

/// The pipeline for a rig (boxed: it is large).
pub fn pipeline(rig: &SimRig) -> Box<CloudPipeline> {
    Box::new(CloudPipeline::new(PipelineConfig::default(), rig.volume))
}

/// Fires one pulse and runs the pipeline on every camera's frames; panics if a camera
/// failed (tests expect all four).
pub fn step(rig: &mut SimRig, pipe: &mut CloudPipeline) -> FrameSetStats {
    if let Err(e) = rig.trigger.fire() {
        panic!("trigger: {e}");
    }
    let models = rig.camera_models();
    let stats = pipe.capture_and_process(&mut rig.cameras, &models);
    for (slot, c) in stats.cameras.iter().take(models.len()).enumerate() {
        if !matches!(c, CameraOutcome::Detected(_)) {
            panic!("pipeline, camera slot {slot}: {c:?}");
        }
    }
    stats
}

/// True markers of the last frame set: those of the first camera (all cameras share the
/// mid-exposure time unless trigger jitter is on, where they differ by microseconds).
pub fn truth(rig: &SimRig) -> [Vec3; MARKER_COUNT] {
    rig.cameras[0].truth().markers_world_mm
}

/// Scores the pipeline's cloud against the truth with a gate of `gate_mm`.
pub fn score(rig: &SimRig, pipe: &CloudPipeline, gate_mm: f32) -> CloudMatch {
    match_cloud(
        &truth(rig),
        &rig.observable(),
        pipe.cloud().points(),
        gate_mm,
    )
}

/// Percentile (0..=100) of a sample, by nearest rank; NaN for an empty one.
pub fn percentile(values: &mut [f32], p: f32) -> f32 {
    if values.is_empty() {
        return f32::NAN;
    }
    values.sort_unstable_by(f32::total_cmp);
    let rank = ((p / 100.0) * (values.len() - 1) as f32).round() as usize;
    values[rank.min(values.len() - 1)]
}

/// A UDP port on localhost and a thread that decodes every datagram to it with `on_frame`
/// until the stream stops for 5 s (the box's pose stream, in the loop tests).
pub fn receive(
    mut on_frame: impl FnMut(democap_core::wire::Datagram) + Send + 'static,
) -> (u16, std::thread::JoinHandle<()>) {
    let bound = std::net::UdpSocket::bind("127.0.0.1:0").and_then(|rx| {
        rx.set_read_timeout(Some(std::time::Duration::from_secs(5)))?;
        let port = rx.local_addr()?.port();
        Ok((rx, port))
    });
    let (rx, port) = match bound {
        Ok(b) => b,
        Err(e) => panic!("a UDP port on localhost: {e}"),
    };
    let thread = std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        while let Ok(n) = rx.recv(&mut buf) {
            if let Ok(d) = democap_core::wire::decode(&buf[..n]) {
                on_frame(d);
            }
        }
    });
    (port, thread)
}
