//! Subject variety for training: the Bandai data has one retargeted skeleton, so statures
//! (about 1.50-1.95 m), limb proportions (+-8%) and how the suit sits (markers +-10 mm)
//! come from here, all seeded.

use democap_core::body::{JOINT_COUNT, JOINT_PARENTS, MARKER_COUNT, joint};
use glam::Vec3;

use crate::rng::Rng;

/// Statures drawn for simulated subjects, mm.
pub const STATURE_RANGE_MM: (f32, f32) = (1500.0, 1950.0);
/// Limb proportions vary by up to this factor either way.
pub const PROPORTION_RANGE: f32 = 0.08;
/// Markers sit up to this far from their nominal place.
pub const MARKER_JITTER_MM: f32 = 10.0;

/// The head joint (skull base) sits at about this share of stature.
const HEAD_JOINT_SHARE_OF_STATURE: f32 = 0.88;

/// One simulated person.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Subject {
    pub stature_mm: f32,
    /// Scale of the whole source skeleton to reach `stature_mm`.
    pub stature_scale: f32,
    /// Extra scale of each joint's bone (from its parent), symmetric left/right.
    pub bone_scale: [f32; JOINT_COUNT],
    /// Fixed marker offsets, each in its parent's bone frame, mm.
    pub marker_jitter_mm: [Vec3; MARKER_COUNT],
}

/// Stature of a skeleton from its joints over a clip: the head joint's 90th-percentile height
/// above the lowest foot point, divided by the head joint's share of stature.
pub fn estimate_stature_mm(frames: &[[Vec3; JOINT_COUNT]]) -> f32 {
    let mut h: Vec<f32> = frames
        .iter()
        .map(|j| {
            let floor = [
                joint::LEFT_FOOT,
                joint::LEFT_TOE_BASE,
                joint::RIGHT_FOOT,
                joint::RIGHT_TOE_BASE,
            ]
            .iter()
            .map(|i| j[*i].y)
            .fold(f32::INFINITY, f32::min);
            j[joint::HEAD].y - floor
        })
        .collect();
    if h.is_empty() {
        return 1700.0;
    }
    h.sort_unstable_by(f32::total_cmp);
    h[(h.len() - 1) * 9 / 10] / HEAD_JOINT_SHARE_OF_STATURE
}

impl Subject {
    /// The source skeleton unchanged.
    pub fn identity(source_stature_mm: f32) -> Self {
        Self {
            stature_mm: source_stature_mm,
            stature_scale: 1.0,
            bone_scale: [1.0; JOINT_COUNT],
            marker_jitter_mm: [Vec3::ZERO; MARKER_COUNT],
        }
    }

    /// A random subject for a source skeleton of `source_stature_mm`.
    pub fn sample(rng: &mut Rng, source_stature_mm: f32) -> Self {
        let stature_mm = rng.range(STATURE_RANGE_MM.0, STATURE_RANGE_MM.1);
        let mut bone_scale = [1.0f32; JOINT_COUNT];
        // Groups of bones scaled together (left and right alike).
        let groups: [&[usize]; 9] = [
            &[joint::SPINE1, joint::SPINE2, joint::NECK],
            &[joint::HEAD],
            &[joint::RIGHT_ARM, joint::LEFT_ARM],
            &[joint::RIGHT_FORE_ARM, joint::LEFT_FORE_ARM],
            &[joint::RIGHT_HAND, joint::LEFT_HAND],
            &[joint::RIGHT_UP_LEG, joint::LEFT_UP_LEG],
            &[joint::RIGHT_LEG, joint::LEFT_LEG],
            &[joint::RIGHT_FOOT, joint::LEFT_FOOT],
            &[joint::RIGHT_TOE_BASE, joint::LEFT_TOE_BASE],
        ];
        for g in groups {
            let s = 1.0 + rng.range(-PROPORTION_RANGE, PROPORTION_RANGE);
            for j in g {
                bone_scale[*j] = s;
            }
        }
        let mut marker_jitter_mm = [Vec3::ZERO; MARKER_COUNT];
        for m in marker_jitter_mm.iter_mut() {
            // Uniform in a ball of radius MARKER_JITTER_MM.
            loop {
                let v = Vec3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                );
                if v.length_squared() <= 1.0 {
                    *m = v * MARKER_JITTER_MM;
                    break;
                }
            }
        }
        Self {
            stature_mm,
            stature_scale: stature_mm / source_stature_mm.max(1.0),
            bone_scale,
            marker_jitter_mm,
        }
    }

    /// This subject's joints for a pose of the source skeleton: scaled about the floor
    /// point under the hips, bones rescaled from the root out, then moved vertically so the
    /// feet keep their (scaled) height above the floor.
    pub fn apply(&self, source: &[Vec3; JOINT_COUNT], out: &mut [Vec3; JOINT_COUNT]) {
        let s = self.stature_scale;
        let root = source[joint::HIPS];
        let floor_point = Vec3::new(root.x, 0.0, root.z);
        out[joint::HIPS] = floor_point + (root - floor_point) * s;
        for j in 1..JOINT_COUNT {
            let parent = JOINT_PARENTS[j].map_or(joint::HIPS, |p| p as usize);
            out[j] = out[parent] + (source[j] - source[parent]) * s * self.bone_scale[j];
        }
        let feet = [
            joint::LEFT_FOOT,
            joint::LEFT_TOE_BASE,
            joint::RIGHT_FOOT,
            joint::RIGHT_TOE_BASE,
        ];
        let low =
            |p: &[Vec3; JOINT_COUNT]| feet.iter().map(|i| p[*i].y).fold(f32::INFINITY, f32::min);
        let dy = low(source) * s - low(out);
        for p in out.iter_mut() {
            p.y += dy;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::BodyPose;
    use crate::motion::{MotionSource, StandingPose};

    fn standing() -> [Vec3; JOINT_COUNT] {
        let mut p = BodyPose::default();
        StandingPose {
            position_mm: Vec3::new(200.0, 0.0, 100.0),
            yaw: 0.3,
            arms_abduct: 0.2,
        }
        .sample(0, &mut p);
        let mut j = [Vec3::ZERO; JOINT_COUNT];
        j.copy_from_slice(p.joints());
        j
    }

    #[test]
    fn subjects_vary_within_the_stated_ranges_and_keep_feet_down() {
        let src = standing();
        let stature = estimate_stature_mm(&[src]);
        assert!((1600.0..1850.0).contains(&stature), "{stature}");
        let mut rng = Rng::new(5);
        let mut out = [Vec3::ZERO; JOINT_COUNT];
        for _ in 0..50 {
            let s = Subject::sample(&mut rng, stature);
            assert!((1500.0..=1950.0).contains(&s.stature_mm));
            assert!(s.bone_scale.iter().all(|b| (0.92..=1.08).contains(b)));
            assert!(s.marker_jitter_mm.iter().all(|v| v.length() <= 10.0 + 1e-4));
            assert_eq!(
                s.bone_scale[joint::LEFT_LEG],
                s.bone_scale[joint::RIGHT_LEG]
            );
            s.apply(&src, &mut out);
            let new_stature = estimate_stature_mm(&[out]);
            // Proportions move the head by a few percent around the drawn stature.
            assert!(
                (new_stature / s.stature_mm - 1.0).abs() < 0.1,
                "{new_stature} vs {}",
                s.stature_mm
            );
            let low = out[joint::LEFT_TOE_BASE]
                .y
                .min(out[joint::RIGHT_TOE_BASE].y);
            let low_src = src[joint::LEFT_TOE_BASE]
                .y
                .min(src[joint::RIGHT_TOE_BASE].y);
            assert!(
                (low - low_src * s.stature_scale).abs() < 30.0,
                "feet at {low}"
            );
        }
        let id = Subject::identity(stature);
        id.apply(&src, &mut out);
        assert!(
            out.iter()
                .zip(src.iter())
                .all(|(a, b)| a.distance(*b) < 1e-3)
        );
    }
}
