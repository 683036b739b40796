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
    /// The subject's fixed marker offsets from the nominal placement, each in its parent's
    /// bone frame, mm (see [`crate::subject`]).
    pub marker_jitter_mm: [Vec3; MARKER_COUNT],
}

impl Default for BodyPose {
    fn default() -> Self {
        Self {
            points: [Vec3::ZERO; POINT_COUNT],
            forward: Vec3::Z,
            marker_jitter_mm: [Vec3::ZERO; MARKER_COUNT],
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

/// A marker's centre and outward normal (world frame).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MarkerState {
    pub position_mm: Vec3,
    pub normal: Vec3,
}

/// Marker centres and normals of a pose, from the placement fitted on real Vicon data
/// ([`crate::placement::PLACEMENT`]).
pub fn markers(pose: &BodyPose, out: &mut [MarkerState; MARKER_COUNT]) {
    let mut joints = [Vec3::ZERO; JOINT_COUNT];
    joints.copy_from_slice(pose.joints());
    let mut p = [Vec3::ZERO; MARKER_COUNT];
    let mut n = [Vec3::ZERO; MARKER_COUNT];
    crate::placement::apply(
        &crate::placement::PLACEMENT,
        &joints,
        &pose.marker_jitter_mm,
        &mut p,
        &mut n,
    );
    for ((m, p), n) in out.iter_mut().zip(p).zip(n) {
        *m = MarkerState {
            position_mm: p,
            normal: n,
        };
    }
}

/// Smallest capsule radius after shrinking, mm.
const MIN_CAPSULE_RADIUS_MM: f32 = 20.0;

/// The capsules of a pose, each shrunk where needed so that no marker lies inside it (the
/// suit's markers sit on the body surface; a capsule is only an approximation of it).
pub fn capsules_around(
    pose: &BodyPose,
    markers: &[MarkerState; MARKER_COUNT],
    out: &mut [Capsule; CAPSULES.len()],
) {
    capsules(pose, out);
    for c in out.iter_mut() {
        for m in markers {
            let d = distance_to_segment(m.position_mm, c.a, c.b) - MARKER_RADIUS_MM - 1.0;
            if d < c.radius_mm {
                c.radius_mm = d.max(MIN_CAPSULE_RADIUS_MM);
            }
        }
    }
}

/// Distance from `p` to the segment a-b.
pub fn distance_to_segment(p: Vec3, a: Vec3, b: Vec3) -> f32 {
    let ab = b - a;
    let t = if ab.length_squared() > 0.0 {
        ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    p.distance(a + ab * t)
}

impl BodyPose {
    /// A pose from the 19 joints (mm, world): the end sites continue the head, hands by
    /// fixed lengths, the facing direction comes from the hips and shoulders.
    pub fn from_joints(joints: &[Vec3; JOINT_COUNT]) -> Self {
        let mut points = [Vec3::ZERO; POINT_COUNT];
        points[..JOINT_COUNT].copy_from_slice(joints);
        let shoulders = (joints[joint::LEFT_ARM] + joints[joint::RIGHT_ARM]) * 0.5;
        let head_dir = (joints[joint::HEAD] - shoulders).normalize_or(Vec3::Y);
        points[HEAD_TOP] = joints[joint::HEAD] + head_dir * 120.0;
        for (hand, fore, end) in [
            (joint::RIGHT_HAND, joint::RIGHT_FORE_ARM, RIGHT_HAND_END),
            (joint::LEFT_HAND, joint::LEFT_FORE_ARM, LEFT_HAND_END),
        ] {
            let d = (joints[hand] - joints[fore]).normalize_or(-Vec3::Y);
            points[end] = joints[hand] + d * 170.0;
        }
        let lateral = joints[joint::LEFT_UP_LEG] - joints[joint::RIGHT_UP_LEG]
            + (joints[joint::LEFT_ARM] - joints[joint::RIGHT_ARM]);
        let forward = Vec3::new(lateral.x, 0.0, lateral.z)
            .cross(Vec3::Y)
            .normalize_or(Vec3::Z);
        Self {
            points,
            forward,
            marker_jitter_mm: [Vec3::ZERO; MARKER_COUNT],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{MotionSource, ProceduralWalk};
    use democap_core::body::marker_index;

    #[test]
    fn markers_sit_on_their_side_of_the_body_and_outside_the_capsules() {
        let walk = ProceduralWalk::new(3);
        let mut pose = BodyPose::default();
        walk.sample(0, &mut pose);
        let mut m = [MarkerState::default(); MARKER_COUNT];
        markers(&pose, &mut m);
        let hips = pose.points[joint::HIPS];
        let right = pose.right();
        for (i, label) in democap_core::body::MARKER_LABELS.iter().enumerate() {
            // In the real SFU data LMWT is front-centre and RMWT back-centre of the waist.
            if *label == "LMWT" || *label == "RMWT" {
                continue;
            }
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
        let mut caps = [Capsule {
            a: Vec3::ZERO,
            b: Vec3::ZERO,
            radius_mm: 0.0,
        }; CAPSULES.len()];
        capsules_around(&pose, &m, &mut caps);
        for c in &caps {
            for (i, mk) in m.iter().enumerate() {
                let d = distance_to_segment(mk.position_mm, c.a, c.b);
                assert!(
                    d >= c.radius_mm + MARKER_RADIUS_MM || c.radius_mm == MIN_CAPSULE_RADIUS_MM,
                    "marker {i} inside a capsule"
                );
            }
        }
    }

    #[test]
    fn from_joints_faces_forward() {
        let walk = ProceduralWalk::new(4);
        let mut pose = BodyPose::default();
        walk.sample(123_000_000, &mut pose);
        let mut j = [Vec3::ZERO; JOINT_COUNT];
        j.copy_from_slice(pose.joints());
        let rebuilt = BodyPose::from_joints(&j);
        assert!(rebuilt.forward.dot(pose.forward) > 0.95);
    }
}
