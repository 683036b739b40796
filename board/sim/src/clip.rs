//! Playback of recorded motion (a BVH joint track) as a [`MotionSource`], worn by a
//! [`Subject`] and placed in the capture volume.

use democap_core::body::JOINT_COUNT;
use glam::{Quat, Vec3};

use crate::body::BodyPose;
use crate::bvh::JointTrack;
use crate::motion::MotionSource;
use crate::subject::Subject;

/// A clip played by a subject: rotated about Y by `yaw` and moved so that the clip's mean
/// hips position lands on `centre_mm` (horizontally). Clips that travel far (dashes, long
/// walks) leave a 4 m capture space; with [`ClipMotion::wrapped`] the hips' horizontal path
/// is wrapped into a square around the centre instead, which keeps every frame's pose and
/// facing and only moves where it happens (right for per-frame models).
#[derive(Clone, Debug)]
pub struct ClipMotion {
    track: JointTrack,
    subject: Subject,
    rotation: Quat,
    translation: Vec3,
    centre_mm: Vec3,
    wrap_half_extent_mm: Option<f32>,
}

impl ClipMotion {
    pub fn new(track: JointTrack, subject: Subject, yaw: f32, centre_mm: Vec3) -> Self {
        let mean = track.mean_hips_mm();
        let rotation = Quat::from_rotation_y(yaw);
        let mean_rotated = rotation * Vec3::new(mean.x, 0.0, mean.z);
        let translation = Vec3::new(
            centre_mm.x - mean_rotated.x,
            0.0,
            centre_mm.z - mean_rotated.z,
        );
        Self {
            track,
            subject,
            rotation,
            translation,
            centre_mm,
            wrap_half_extent_mm: None,
        }
    }

    /// Wraps the hips' horizontal path into a square of `half_extent_mm` around the centre.
    pub fn wrapped(mut self, half_extent_mm: f32) -> Self {
        self.wrap_half_extent_mm = Some(half_extent_mm.max(1.0));
        self
    }

    pub fn duration_secs(&self) -> f64 {
        self.track.len().saturating_sub(1) as f64 * self.track.frame_time_secs
    }

    pub fn subject(&self) -> &Subject {
        &self.subject
    }

    /// The subject's 19 joints at `time_secs` (linear between frames, clamped to the clip).
    pub fn joints_at(&self, time_secs: f64, out: &mut [Vec3; JOINT_COUNT]) {
        let n = self.track.len();
        if n == 0 {
            *out = [Vec3::ZERO; JOINT_COUNT];
            return;
        }
        let f = (time_secs / self.track.frame_time_secs).clamp(0.0, (n - 1) as f64);
        let i = f.floor() as usize;
        let k = (i + 1).min(n - 1);
        let a = (f - i as f64) as f32;
        let mut src = [Vec3::ZERO; JOINT_COUNT];
        for (j, s) in src.iter_mut().enumerate() {
            let p = self.track.joints_mm[i][j].lerp(self.track.joints_mm[k][j], a);
            *s = self.rotation * p + self.translation;
        }
        if let Some(h) = self.wrap_half_extent_mm {
            let shift = wrap_shift(src[democap_core::body::joint::HIPS] - self.centre_mm, h);
            for s in src.iter_mut() {
                *s += shift;
            }
        }
        self.subject.apply(&src, out);
    }
}

/// The horizontal shift that wraps `offset` (hips minus centre) into the square of
/// `half_extent_mm` around the centre.
pub fn wrap_shift(offset: Vec3, half_extent_mm: f32) -> Vec3 {
    let h = half_extent_mm;
    let wrap = |v: f32| (v + h).rem_euclid(2.0 * h) - h;
    Vec3::new(wrap(offset.x) - offset.x, 0.0, wrap(offset.z) - offset.z)
}

impl MotionSource for ClipMotion {
    fn sample(&self, time_nanos: u64, out: &mut BodyPose) {
        let mut j = [Vec3::ZERO; JOINT_COUNT];
        self.joints_at(time_nanos as f64 * 1e-9, &mut j);
        *out = BodyPose::from_joints(&j);
        out.marker_jitter_mm = self.subject.marker_jitter_mm;
    }
}
