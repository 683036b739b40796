//! Driving a calibration on the simulated rig (point-level path): the wand wave, the
//! L-frame, and re-expressing observations through an estimated calibration.

use democap_calib::objects::{Detection, Objects, detections};
use democap_calib::solve::{CameraInfo, Collector};
use democap_core::detect::Observations;
use democap_core::frame::CameraModel;
use democap_sim::RigConfig;
use democap_sim::points::PointSim;
use democap_sim::props::{WandMotion, lframe_markers, nobody};
use glam::{DAffine3, DQuat, Vec3};

/// Where the L-frame lies in the simulator's world, and its heading.
pub const LFRAME_CORNER_MM: Vec3 = Vec3::new(-300.0, 0.0, 200.0);
pub const LFRAME_YAW: f32 = 0.3;

pub fn camera_infos(cfg: &RigConfig) -> Vec<CameraInfo> {
    (0..cfg.cameras.len())
        .filter_map(|i| {
            let m = cfg.camera_model(i).ok()?;
            Some(CameraInfo {
                id: m.id(),
                serial: format!("SIM-{}", m.id()),
                intrinsics: *m.intrinsics(),
            })
        })
        .collect()
}

/// Each camera's detections of one observed frame set.
pub fn per_camera(sim: &PointSim, obs: &Observations) -> Vec<Vec<Detection>> {
    sim.camera_models()
        .map(|m| detections(obs.as_slice(), m.id(), m.intrinsics()))
        .collect()
}

/// Waves the wand until the collector has enough (or `max_frames`); returns frames used.
pub fn wave(sim: &mut PointSim, collector: &mut Collector, seed: u64, max_frames: usize) -> usize {
    let w = collector.objects.wand;
    let wand = WandMotion::new(w.a_to_middle_mm as f32, w.middle_to_b_mm as f32, seed);
    let body = nobody();
    let mut obs = Observations::new();
    for f in 0..max_frames {
        obs.clear();
        sim.observe_markers(&body, &wand.markers(f as f32 / 30.0), 0xff, &mut obs);
        let d = per_camera(sim, &obs);
        collector.add_frame(&d);
        if f % 30 == 29 && collector.enough() {
            return f + 1;
        }
    }
    max_frames
}

/// A second of the L-frame lying still.
pub fn floor_step(sim: &mut PointSim, objects: &Objects) -> Vec<Vec<Vec<Detection>>> {
    let l = objects.lframe;
    let markers = lframe_markers(
        LFRAME_CORNER_MM,
        LFRAME_YAW,
        l.x_arm_mm as f32,
        l.z_arm_mm as f32,
        l.marker_radius_mm as f32,
    );
    let body = nobody();
    let mut obs = Observations::new();
    (0..30)
        .map(|_| {
            obs.clear();
            sim.observe_markers(&body, &markers, 0xff, &mut obs);
            per_camera(sim, &obs)
        })
        .collect()
}

/// The simulator's world from the L-frame's (the calibration's world).
pub fn sim_world_from_lframe() -> DAffine3 {
    DAffine3::from_rotation_translation(
        DQuat::from_rotation_y(LFRAME_YAW as f64),
        LFRAME_CORNER_MM.as_dvec3(),
    )
}

/// A camera model as an f64 affine.
pub fn affine(m: &CameraModel) -> DAffine3 {
    let a = m.world_from_camera();
    DAffine3::from_mat3_translation(
        glam::DMat3::from_cols(
            a.matrix3.x_axis.as_dvec3(),
            a.matrix3.y_axis.as_dvec3(),
            a.matrix3.z_axis.as_dvec3(),
        ),
        a.translation.as_dvec3(),
    )
}

/// Moves observations made with the true cameras (`truth`) into the world a box with
/// calibration `believed` (sim world frame) would compute.
pub fn reexpress(
    obs: &mut Observations,
    truth: &[DAffine3],
    believed: &[DAffine3],
) -> Observations {
    let mut out = Observations::new();
    for o in obs.as_slice() {
        let k = o.camera_id as usize;
        let cam = truth[k]
            .inverse()
            .transform_point3(o.position_world_mm.as_dvec3());
        let p = believed[k].transform_point3(cam);
        let mut o2 = *o;
        o2.position_world_mm = p.as_vec3();
        out.push(o2);
    }
    out
}
