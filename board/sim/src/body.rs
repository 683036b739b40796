//! A body for the simulator: the 19 DeMoCap joints plus three end sites, capsules that
//! approximate limbs and torso for occlusion and depth, and a rough placement of the 53
//! markers on those capsules. (The calibrated placement, fitted on real Vicon data, replaces
//! the table below in the data issue; the simulator only needs positions and normals.)

use democap_core::body::{JOINT_COUNT, MARKER_COUNT, joint};
use glam::Vec3;

/// Index of the head-top end site in [`BodyPose::points`].
pub const HEAD_TOP: usize = JOINT_COUNT;
/// Index of the right hand's end site.
pub const RIGHT_HAND_END: usize = JOINT_COUNT + 1;
/// Index of the left hand's end site.
pub const LEFT_HAND_END: usize = JOINT_COUNT + 2;
/// Joints plus end sites.
pub const POINT_COUNT: usize = JOINT_COUNT + 3;

/// Marker sphere radius (14 mm markers).
pub const MARKER_RADIUS_MM: f32 = 7.0;

/// One body pose in the world frame (mm, Y up).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyPose {
    /// The 19 joints (indices of `democap_core::body::joint`), then the end sites.
    pub points: [Vec3; POINT_COUNT],
    /// Horizontal unit vector the body faces.
    pub forward: Vec3,
}

impl Default for BodyPose {
    fn default() -> Self {
        Self {
            points: [Vec3::ZERO; POINT_COUNT],
            forward: Vec3::Z,
        }
    }
}

impl BodyPose {
    /// The body's right, horizontal.
    pub fn right(&self) -> Vec3 {
        self.forward.cross(Vec3::Y)
    }

    /// The 19 joints.
    pub fn joints(&self) -> &[Vec3] {
        &self.points[..JOINT_COUNT]
    }
}

/// A capsule: the points within `radius_mm` of the segment a-b.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Capsule {
    pub a: Vec3,
    pub b: Vec3,
    pub radius_mm: f32,
}

/// The capsules of the body: (point a, point b, radius mm).
pub const CAPSULES: [(usize, usize, f32); 19] = [
    (joint::RIGHT_UP_LEG, joint::LEFT_UP_LEG, 95.0), // 0 pelvis
    (joint::HIPS, joint::SPINE1, 120.0),             // 1 abdomen
    (joint::SPINE1, joint::SPINE2, 125.0),           // 2 lower chest
    (joint::SPINE2, joint::NECK, 125.0),             // 3 chest
    (joint::RIGHT_ARM, joint::LEFT_ARM, 55.0),       // 4 shoulder girdle
    (joint::NECK, joint::HEAD, 50.0),                // 5 neck
    (joint::HEAD, HEAD_TOP, 88.0),                   // 6 head
    (joint::RIGHT_ARM, joint::RIGHT_FORE_ARM, 46.0), // 7
    (joint::RIGHT_FORE_ARM, joint::RIGHT_HAND, 38.0),
    (joint::RIGHT_HAND, RIGHT_HAND_END, 32.0),
    (joint::LEFT_ARM, joint::LEFT_FORE_ARM, 46.0), // 10
    (joint::LEFT_FORE_ARM, joint::LEFT_HAND, 38.0),
    (joint::LEFT_HAND, LEFT_HAND_END, 32.0),
    (joint::RIGHT_UP_LEG, joint::RIGHT_LEG, 72.0), // 13
    (joint::RIGHT_LEG, joint::RIGHT_FOOT, 50.0),
    (joint::RIGHT_FOOT, joint::RIGHT_TOE_BASE, 36.0),
    (joint::LEFT_UP_LEG, joint::LEFT_LEG, 72.0), // 16
    (joint::LEFT_LEG, joint::LEFT_FOOT, 50.0),
    (joint::LEFT_FOOT, joint::LEFT_TOE_BASE, 36.0),
];

/// The capsules of a pose.
pub fn capsules(pose: &BodyPose, out: &mut [Capsule; CAPSULES.len()]) {
    for (c, &(a, b, r)) in out.iter_mut().zip(CAPSULES.iter()) {
        *c = Capsule {
            a: pose.points[a],
            b: pose.points[b],
            radius_mm: r,
        };
    }
}

/// Where a marker sits: on capsule `capsule` at fraction `t` from a to b, pushed out along
/// `normal_body` = (forward, up, right) components. At t = 0 or 1 (an end cap) the normal
/// is used as given; elsewhere its component along the capsule axis is removed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MarkerPlacement {
    pub capsule: usize,
    pub t: f32,
    pub normal_body: [f32; 3],
}

const fn mp(capsule: usize, t: f32, f: f32, u: f32, r: f32) -> MarkerPlacement {
    MarkerPlacement {
        capsule,
        t,
        normal_body: [f, u, r],
    }
}

/// Rough placement, in `democap_core::body::MARKER_LABELS` order.
pub const MARKER_PLACEMENT: [MarkerPlacement; MARKER_COUNT] = [
    mp(6, 1.0, 0.0, 1.0, 0.0),     // ARIEL: top of head
    mp(3, 0.95, -1.0, 0.3, 0.0),   // C7
    mp(3, 0.9, 1.0, 0.2, 0.0),     // CLAV
    mp(17, 1.0, 0.0, 0.0, -1.0),   // LANK
    mp(6, 0.5, -1.0, 0.0, -1.0),   // LBHD
    mp(4, 0.9, -1.0, 0.5, 0.0),    // LBSH
    mp(1, 0.2, -1.0, 0.0, -1.0),   // LBWT
    mp(10, 0.97, -1.0, 0.0, -0.5), // LELB
    mp(6, 0.5, 1.0, 0.0, -1.0),    // LFHD
    mp(11, 0.5, 0.0, 0.0, -1.0),   // LFRM
    mp(4, 0.9, 1.0, 0.5, 0.0),     // LFSH
    mp(1, 0.2, 1.0, 0.0, -1.0),    // LFWT
    mp(18, 0.0, -1.0, -0.3, 0.0),  // LHEL
    mp(10, 0.97, 0.3, 0.0, 1.0),   // LIEL
    mp(12, 0.6, 1.0, 0.0, 0.3),    // LIHAND
    mp(11, 0.95, 1.0, 0.0, 0.0),   // LIWR
    mp(17, 0.02, 0.0, 0.0, -1.0),  // LKNE
    mp(17, 0.02, 0.0, 0.0, 1.0),   // LKNI
    mp(18, 0.7, 0.0, 0.4, 1.0),    // LMT1
    mp(18, 0.7, 0.0, 0.4, -1.0),   // LMT5
    mp(12, 0.6, -1.0, 0.0, -0.5),  // LOHAND
    mp(11, 0.95, -1.0, 0.0, 0.0),  // LOWR
    mp(17, 0.5, 1.0, 0.0, -0.3),   // LSHN
    mp(16, 0.5, 0.3, 0.0, -1.0),   // LTHI
    mp(18, 1.0, 1.0, 0.3, 0.0),    // LTOE
    mp(10, 0.5, -0.5, 0.0, -1.0),  // LUPA
    mp(14, 1.0, 0.0, 0.0, 1.0),    // RANK
    mp(6, 0.5, -1.0, 0.0, 1.0),    // RBHD
    mp(4, 0.1, -1.0, 0.5, 0.0),    // RBSH
    mp(1, 0.2, -1.0, 0.0, 1.0),    // RBWT
    mp(7, 0.97, -1.0, 0.0, 0.5),   // RELB
    mp(6, 0.5, 1.0, 0.0, 1.0),     // RFHD
    mp(8, 0.5, 0.0, 0.0, 1.0),     // RFRM
    mp(4, 0.1, 1.0, 0.5, 0.0),     // RFSH
    mp(1, 0.2, 1.0, 0.0, 1.0),     // RFWT
    mp(15, 0.0, -1.0, -0.3, 0.0),  // RHEL
    mp(7, 0.97, 0.3, 0.0, -1.0),   // RIEL
    mp(9, 0.6, 1.0, 0.0, -0.3),    // RIHAND
    mp(8, 0.95, 1.0, 0.0, 0.0),    // RIWR
    mp(14, 0.02, 0.0, 0.0, 1.0),   // RKNE
    mp(14, 0.02, 0.0, 0.0, -1.0),  // RKNI
    mp(15, 0.7, 0.0, 0.4, -1.0),   // RMT1
    mp(15, 0.7, 0.0, 0.4, 1.0),    // RMT5
    mp(9, 0.6, -1.0, 0.0, 0.5),    // ROHAND
    mp(8, 0.95, -1.0, 0.0, 0.0),   // ROWR
    mp(14, 0.5, 1.0, 0.0, 0.3),    // RSHN
    mp(13, 0.5, 0.3, 0.0, 1.0),    // RTHI
    mp(15, 1.0, 1.0, 0.3, 0.0),    // RTOE
    mp(7, 0.5, -0.5, 0.0, 1.0),    // RUPA
    mp(3, 0.5, 1.0, 0.0, 0.0),     // STRN
    mp(2, 0.8, -1.0, 0.0, 0.0),    // T10
    mp(1, 0.3, 0.0, 0.0, -1.0),    // LMWT
    mp(1, 0.3, 0.0, 0.0, 1.0),     // RMWT
];

/// A marker's centre and outward normal (world frame).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MarkerState {
    pub position_mm: Vec3,
    pub normal: Vec3,
}

/// Marker centres and normals of a pose.
pub fn markers(pose: &BodyPose, out: &mut [MarkerState; MARKER_COUNT]) {
    let f = pose.forward;
    let u = Vec3::Y;
    let r = pose.right();
    for (m, place) in out.iter_mut().zip(MARKER_PLACEMENT.iter()) {
        let (a, b, radius) = CAPSULES[place.capsule];
        let (pa, pb) = (pose.points[a], pose.points[b]);
        let [nf, nu, nr] = place.normal_body;
        let mut n = (f * nf + u * nu + r * nr).normalize_or(f);
        let on_axis = pa.lerp(pb, place.t);
        if place.t > 0.0 && place.t < 1.0 {
            let axis = (pb - pa).normalize_or_zero();
            let perp = n - axis * n.dot(axis);
            n = perp.normalize_or(n);
        }
        *m = MarkerState {
            position_mm: on_axis + n * (radius + MARKER_RADIUS_MM),
            normal: n,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{MotionSource, ProceduralWalk};
    use democap_core::body::marker_index;

    #[test]
    fn markers_sit_on_their_side_of_the_body() {
        let walk = ProceduralWalk::new(3);
        let mut pose = BodyPose::default();
        walk.sample(0, &mut pose);
        let mut m = [MarkerState::default(); MARKER_COUNT];
        markers(&pose, &mut m);
        let hips = pose.points[joint::HIPS];
        let right = pose.right();
        for (i, label) in democap_core::body::MARKER_LABELS.iter().enumerate() {
            let side = (m[i].position_mm - hips).dot(right);
            if label.starts_with('L') {
                assert!(side < 0.0, "{label} is on the right ({side} mm)");
            }
            if label.starts_with('R') {
                assert!(side > 0.0, "{label} is on the left ({side} mm)");
            }
            assert!((m[i].normal.length() - 1.0).abs() < 1e-4);
        }
        let top = m[marker_index("ARIEL").unwrap()].position_mm.y;
        assert!(m.iter().all(|x| x.position_mm.y <= top + 1e-3));
        let lank = m[marker_index("LANK").unwrap()].position_mm;
        assert!(lank.distance(pose.points[joint::LEFT_FOOT]) < 80.0);
    }
}
