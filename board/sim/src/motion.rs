//! Motion sources: a body pose as a function of time. The simulator samples them at each
//! camera's own mid-exposure time (and at the start and end of the exposure for blur).
//! BVH playback of real motion capture implements the same trait (data issue).

use democap_core::body::joint;
use glam::{Quat, Vec3};

use crate::body::{BodyPose, HEAD_TOP, LEFT_HAND_END, RIGHT_HAND_END};
use crate::rng::Rng;

/// A body pose as a function of time. Must not allocate: it runs in the frame loop.
pub trait MotionSource: Send + Sync {
    fn sample(&self, time_nanos: u64, out: &mut BodyPose);
}

/// Joint angles of the procedural skeleton, radians.
#[derive(Clone, Copy, Debug, Default)]
struct Angles {
    hip_flex: [f32; 2],
    knee_flex: [f32; 2],
    shoulder_flex: [f32; 2],
    shoulder_abduct: [f32; 2],
    elbow_flex: [f32; 2],
    bob_mm: f32,
}

/// Segment lengths of the procedural skeleton (a ~1.74 m adult), mm.
#[derive(Clone, Copy, Debug)]
pub struct Proportions {
    pub hips_height_mm: f32,
    pub scale: f32,
}

impl Default for Proportions {
    fn default() -> Self {
        Self {
            hips_height_mm: 950.0,
            scale: 1.0,
        }
    }
}

fn build_pose(root_xz: Vec3, yaw: f32, a: &Angles, prop: &Proportions, out: &mut BodyPose) {
    let s = prop.scale;
    // Local frame: forward +Z, up +Y, right = forward x up = -X.
    let fwd = Vec3::Z;
    let up = Vec3::Y;
    let right = fwd.cross(up);
    let p = &mut out.points;
    let hips = Vec3::new(0.0, prop.hips_height_mm * s + a.bob_mm, 0.0);
    p[joint::HIPS] = hips;
    p[joint::SPINE1] = hips + up * 110.0 * s;
    p[joint::SPINE2] = p[joint::SPINE1] + up * 150.0 * s;
    p[joint::NECK] = p[joint::SPINE2] + up * 220.0 * s;
    p[joint::HEAD] = p[joint::NECK] + (up * 100.0 + fwd * 20.0) * s;
    p[HEAD_TOP] = p[joint::HEAD] + up * 120.0 * s;
    let down = -up;
    // Legs: flexion rotates the down vector towards forward about the lateral axis.
    for (side, (up_leg, leg, foot, toe)) in [
        (
            joint::RIGHT_UP_LEG,
            joint::RIGHT_LEG,
            joint::RIGHT_FOOT,
            joint::RIGHT_TOE_BASE,
        ),
        (
            joint::LEFT_UP_LEG,
            joint::LEFT_LEG,
            joint::LEFT_FOOT,
            joint::LEFT_TOE_BASE,
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let sign = if side == 0 { 1.0 } else { -1.0 };
        let hip = hips + (down * 60.0 + right * sign * 95.0) * s;
        let thigh = Quat::from_axis_angle(right, a.hip_flex[side]);
        let shin = Quat::from_axis_angle(right, a.hip_flex[side] - a.knee_flex[side]);
        p[up_leg] = hip;
        p[leg] = hip + thigh * down * 420.0 * s;
        p[foot] = p[leg] + shin * down * 390.0 * s;
        let foot_rot = Quat::from_axis_angle(right, 0.5 * (a.hip_flex[side] - a.knee_flex[side]));
        p[toe] = p[foot] + foot_rot * (fwd * 140.0 - up * 45.0) * s;
    }
    // Arms: flexion about the lateral axis, abduction about the forward axis, elbow flexion.
    for (side, (arm, fore, hand, end)) in [
        (
            joint::RIGHT_ARM,
            joint::RIGHT_FORE_ARM,
            joint::RIGHT_HAND,
            RIGHT_HAND_END,
        ),
        (
            joint::LEFT_ARM,
            joint::LEFT_FORE_ARM,
            joint::LEFT_HAND,
            LEFT_HAND_END,
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let sign = if side == 0 { 1.0 } else { -1.0 };
        let shoulder = p[joint::SPINE2] + (up * 190.0 + right * sign * 175.0) * s;
        let abduct = Quat::from_axis_angle(fwd, -sign * a.shoulder_abduct[side]);
        let flex = Quat::from_axis_angle(right, a.shoulder_flex[side]);
        let upper = abduct * flex;
        let elbow = upper * Quat::from_axis_angle(right, a.elbow_flex[side]);
        p[arm] = shoulder;
        p[fore] = shoulder + upper * down * 280.0 * s;
        p[hand] = p[fore] + elbow * down * 250.0 * s;
        p[end] = p[hand] + elbow * down * 170.0 * s;
    }
    let world = Quat::from_rotation_y(yaw);
    for q in p.iter_mut() {
        *q = world * *q + root_xz;
    }
    out.forward = world * fwd;
}

/// Walking around a circle with arm swing, and every `raise_period_secs` raising the arms
/// sideways for a while, so occlusions and limb configurations vary. Deterministic for a
/// seed; the seed picks the radius, speed, gait phase and direction.
#[derive(Clone, Debug)]
pub struct ProceduralWalk {
    radius_mm: f32,
    speed_mm_per_sec: f32,
    cadence_hz: f32,
    phase: f32,
    direction: f32,
    raise_period_secs: f32,
    proportions: Proportions,
}

impl ProceduralWalk {
    pub fn new(seed: u64) -> Self {
        let mut r = Rng::derive(seed, 0x57a1);
        Self {
            radius_mm: r.range(500.0, 900.0),
            speed_mm_per_sec: r.range(700.0, 1300.0),
            cadence_hz: r.range(0.8, 1.0),
            phase: r.range(0.0, std::f32::consts::TAU),
            direction: if r.chance(0.5) { 1.0 } else { -1.0 },
            raise_period_secs: r.range(6.0, 10.0),
            proportions: Proportions {
                hips_height_mm: 950.0,
                scale: r.range(0.92, 1.06),
            },
        }
    }
}

impl MotionSource for ProceduralWalk {
    fn sample(&self, time_nanos: u64, out: &mut BodyPose) {
        use std::f32::consts::{FRAC_PI_2, TAU};
        let t = (time_nanos as f64 * 1e-9) as f32;
        let omega = self.direction * self.speed_mm_per_sec / self.radius_mm;
        let theta = self.phase + omega * t;
        let root = Vec3::new(
            self.radius_mm * theta.cos(),
            0.0,
            self.radius_mm * theta.sin(),
        );
        // Facing along the tangent of the circle.
        let tangent = Vec3::new(-theta.sin(), 0.0, theta.cos()) * self.direction;
        let yaw = tangent.x.atan2(tangent.z);
        let g = TAU * self.cadence_hz * t + self.phase;
        let raise_phase = (t / self.raise_period_secs).fract();
        // Arms rise to ~85 degrees and back during the middle third of each period.
        let raise = if (0.33..0.66).contains(&raise_phase) {
            let u = (raise_phase - 0.33) / 0.33;
            (u * std::f32::consts::PI).sin() * 1.5
        } else {
            0.0
        };
        let hip = 0.42 * g.sin();
        let a = Angles {
            hip_flex: [hip, -hip],
            knee_flex: [
                0.1 + 0.6 * (g + FRAC_PI_2).sin().max(0.0),
                0.1 + 0.6 * (g + FRAC_PI_2 + std::f32::consts::PI).sin().max(0.0),
            ],
            shoulder_flex: [-0.35 * g.sin(), 0.35 * g.sin()],
            shoulder_abduct: [0.12 + raise, 0.12 + raise],
            elbow_flex: [0.35 + 0.15 * g.sin(), 0.35 - 0.15 * g.sin()],
            bob_mm: 15.0 * (2.0 * g).cos(),
        };
        build_pose(root, yaw, &a, &self.proportions, out);
    }
}

/// A body standing still: for calibration-style tests and deterministic checks.
#[derive(Clone, Debug)]
pub struct StandingPose {
    pub position_mm: Vec3,
    pub yaw: f32,
    /// Sideways arm angle, radians (0 = arms down, ~1.5 = T-pose).
    pub arms_abduct: f32,
}

impl MotionSource for StandingPose {
    fn sample(&self, _time_nanos: u64, out: &mut BodyPose) {
        let a = Angles {
            shoulder_abduct: [self.arms_abduct; 2],
            elbow_flex: [0.1; 2],
            knee_flex: [0.05; 2],
            ..Angles::default()
        };
        build_pose(
            Vec3::new(self.position_mm.x, 0.0, self.position_mm.z),
            self.yaw,
            &a,
            &Proportions::default(),
            out,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use democap_core::body::JOINT_PARENTS;

    #[test]
    fn walk_is_deterministic_and_bones_keep_length() {
        let w = ProceduralWalk::new(11);
        let mut a = BodyPose::default();
        let mut b = BodyPose::default();
        w.sample(0, &mut a);
        let mut lengths = [0.0f32; 19];
        for (i, p) in JOINT_PARENTS.iter().enumerate() {
            if let Some(p) = p {
                lengths[i] = a.points[i].distance(a.points[*p as usize]);
            }
        }
        for k in 1..50u64 {
            w.sample(k * 100_000_000, &mut b);
            for (i, p) in JOINT_PARENTS.iter().enumerate() {
                if let Some(p) = p {
                    let l = b.points[i].distance(b.points[*p as usize]);
                    assert!((l - lengths[i]).abs() < 1.0, "bone {i} changed length");
                }
            }
            // Feet stay near the floor, head above 1.4 m.
            assert!(b.points[joint::LEFT_TOE_BASE].y > -40.0);
            assert!(b.points[HEAD_TOP].y > 1400.0);
        }
        let mut c = BodyPose::default();
        w.sample(4_900_000_000, &mut b);
        w.sample(4_900_000_000, &mut c);
        assert_eq!(b, c);
    }

    #[test]
    fn standing_pose_faces_its_yaw() {
        let s = StandingPose {
            position_mm: Vec3::new(100.0, 0.0, -200.0),
            yaw: std::f32::consts::FRAC_PI_2,
            arms_abduct: 0.0,
        };
        let mut p = BodyPose::default();
        s.sample(0, &mut p);
        assert!((p.forward - Vec3::X).length() < 1e-5);
        assert!((p.points[joint::HIPS].x - 100.0).abs() < 1e-3);
        // Right hip is on the body's right.
        let r = p.points[joint::RIGHT_UP_LEG] - p.points[joint::HIPS];
        assert!(r.dot(p.right()) > 0.0);
    }
}
