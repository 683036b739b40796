//! Calibration props for the simulator: a wand waved through the volume and an L-frame on
//! the floor. Their markers go in the first slots of a 53-marker array (the rest NaN: not
//! there) with zero normals (free spheres, visible from every side).

use democap_core::body::MARKER_COUNT;
use glam::{Quat, Vec3};

use crate::body::{BodyPose, MarkerState};

/// An empty marker array.
pub fn no_markers() -> [MarkerState; MARKER_COUNT] {
    [MarkerState {
        position_mm: Vec3::NAN,
        normal: Vec3::ZERO,
    }; MARKER_COUNT]
}

/// A body far outside the room: props are observed without anyone occluding them.
pub fn nobody() -> BodyPose {
    let mut p = BodyPose::default();
    for q in p.points.iter_mut() {
        *q = Vec3::new(1.0e6, 0.0, 1.0e6);
    }
    p
}

/// A wand (A, middle, B at the given spacings) moved through the volume along a smooth
/// seeded path, turning as it goes.
#[derive(Clone, Debug)]
pub struct WandMotion {
    pub a_to_middle_mm: f32,
    pub middle_to_b_mm: f32,
    phases: [f32; 6],
    rates: [f32; 6],
}

impl WandMotion {
    pub fn new(a_to_middle_mm: f32, middle_to_b_mm: f32, seed: u64) -> Self {
        let mut r = crate::rng::Rng::derive(seed, 0x3a4d);
        Self {
            a_to_middle_mm,
            middle_to_b_mm,
            phases: std::array::from_fn(|_| r.range(0.0, std::f32::consts::TAU)),
            rates: std::array::from_fn(|_| r.range(0.05, 0.23)),
        }
    }

    /// The wand's three markers at `time_secs`.
    pub fn markers(&self, time_secs: f32) -> [MarkerState; MARKER_COUNT] {
        let w =
            |i: usize| (std::f32::consts::TAU * self.rates[i] * time_secs + self.phases[i]).sin();
        let centre = Vec3::new(1100.0 * w(0), 1100.0 + 750.0 * w(1), 1100.0 * w(2));
        let q = Quat::from_rotation_y(3.0 * w(3))
            * Quat::from_rotation_x(1.6 * w(4))
            * Quat::from_rotation_z(1.6 * w(5));
        let axis = q * Vec3::X;
        let length = self.a_to_middle_mm + self.middle_to_b_mm;
        let a = centre - axis * (length * 0.5);
        let mut m = no_markers();
        for (k, d) in [0.0, self.a_to_middle_mm, length].iter().enumerate() {
            m[k].position_mm = a + axis * *d;
        }
        m
    }
}

/// An L-frame lying on the floor: corner at `corner_mm` (on the floor), +X arm and +Z arm of
/// the given lengths, turned by `yaw` about Y; marker centres `radius_mm` above the floor.
pub fn lframe_markers(
    corner_mm: Vec3,
    yaw: f32,
    x_arm_mm: f32,
    z_arm_mm: f32,
    radius_mm: f32,
) -> [MarkerState; MARKER_COUNT] {
    let q = Quat::from_rotation_y(yaw);
    let up = Vec3::Y * radius_mm;
    let mut m = no_markers();
    m[0].position_mm = corner_mm + up;
    m[1].position_mm = corner_mm + q * Vec3::X * x_arm_mm + up;
    m[2].position_mm = corner_mm + q * Vec3::Z * z_arm_mm + up;
    m
}
