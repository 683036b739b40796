//! Playback of recorded motion (a BVH joint track) as a [`MotionSource`], worn by a
//! [`Subject`] and placed in the capture volume.

use democap_core::body::JOINT_COUNT;
use glam::{Quat, Vec3};

use crate::body::BodyPose;
use crate::bvh::JointTrack;
use crate::motion::MotionSource;
use crate::rng::Rng;
use crate::subject::{Subject, estimate_stature_mm};

/// Half the side of the square the datasets wrap a clip's hips path into (around its
/// centre), mm: a 2 m square, well inside the default rig's 4 m ring.
pub const WRAP_HALF_EXTENT_MM: f32 = 1000.0;

/// How far from the volume centre (each horizontal axis) the datasets put a clip's centre, mm.
pub const CLIP_CENTRE_SPREAD_MM: f32 = 400.0;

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
    yaw_rad: f32,
    wrap_half_extent_mm: Option<f32>,
    looped: bool,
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
            yaw_rad: yaw,
            wrap_half_extent_mm: None,
            looped: false,
        }
    }

    /// Clip `index` of a split made with `seed`, worn and placed as `democap-dataset`
    /// places it: a subject drawn for the clip (from the source's stature), a heading in
    /// [-pi, pi), a centre within [`CLIP_CENTRE_SPREAD_MM`] of the volume centre, the path
    /// wrapped into the square of [`WRAP_HALF_EXTENT_MM`]. The same clip, seed and index
    /// give the same motion in the datasets and in `democap run --motion`.
    pub fn as_in_split(track: JointTrack, seed: u64, index: u64) -> Self {
        let mut rng = Rng::derive(seed, index + 1);
        let subject = Subject::sample(&mut rng, estimate_stature_mm(&track.joints_mm));
        let yaw = rng.range(-std::f32::consts::PI, std::f32::consts::PI);
        let spread = CLIP_CENTRE_SPREAD_MM;
        let centre = Vec3::new(rng.range(-spread, spread), 0.0, rng.range(-spread, spread));
        Self::new(track, subject, yaw, centre).wrapped(WRAP_HALF_EXTENT_MM)
    }

    /// Plays the clip again from its start after its last frame (one frame time later),
    /// for as long as it is sampled; without it, time past the end holds the last frame.
    pub fn looped(mut self) -> Self {
        self.looped = true;
        self
    }

    /// The heading the clip was turned by about Y, radians.
    pub fn yaw_rad(&self) -> f32 {
        self.yaw_rad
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
        let period_secs = n as f64 * self.track.frame_time_secs;
        let time_secs = if self.looped {
            time_secs.rem_euclid(period_secs)
        } else {
            time_secs
        };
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A clip of `n` frames at 30 Hz whose every joint sits at x = 10 mm x frame.
    fn ramp(n: usize) -> JointTrack {
        JointTrack {
            frame_time_secs: 1.0 / 30.0,
            joints_mm: (0..n)
                .map(|f| [Vec3::new(10.0 * f as f32, 900.0, 0.0); JOINT_COUNT])
                .collect(),
        }
    }

    fn hips_x(c: &ClipMotion, t: f64) -> f32 {
        let mut j = [Vec3::ZERO; JOINT_COUNT];
        c.joints_at(t, &mut j);
        j[democap_core::body::joint::HIPS].x
    }

    #[test]
    fn a_looped_clip_starts_again_after_its_last_frame_and_a_plain_one_holds_it() {
        let plain = ClipMotion::new(ramp(4), Subject::identity(1700.0), 0.0, Vec3::ZERO);
        let looped = plain.clone().looped();
        // The clip's mean hips (x = 15) land on the centre: frame f at 10 f - 15.
        for (t, x) in [(0.0, -15.0), (1.5 / 30.0, 0.0), (3.0 / 30.0, 15.0)] {
            assert!((hips_x(&plain, t) - x).abs() < 1e-3, "{t}");
            assert!((hips_x(&looped, t) - x).abs() < 1e-3, "{t}");
        }
        // Past the end: held, or from the start again (4 frames: a 4/30 s period).
        assert!((hips_x(&plain, 5.0 / 30.0) - 15.0).abs() < 1e-3);
        assert!((hips_x(&looped, 4.0 / 30.0) + 15.0).abs() < 1e-3);
        assert!((hips_x(&looped, 5.5 / 30.0) + 0.0).abs() < 1e-3);
        assert!((hips_x(&looped, 9.0 / 30.0) + 5.0).abs() < 1e-3);
    }

    #[test]
    fn a_clip_placed_as_in_a_split_depends_on_its_seed_and_index_only() {
        let a = ClipMotion::as_in_split(ramp(30), 1, 7);
        let b = ClipMotion::as_in_split(ramp(30), 1, 7);
        let other = ClipMotion::as_in_split(ramp(30), 1, 8);
        assert_eq!(a.subject(), b.subject());
        assert_eq!(a.yaw_rad(), b.yaw_rad());
        assert_ne!(a.yaw_rad(), other.yaw_rad());
        assert!((-std::f32::consts::PI..std::f32::consts::PI).contains(&a.yaw_rad()));
        // Its centre within the spread of the volume centre, its path wrapped around it.
        let mut j = [Vec3::ZERO; JOINT_COUNT];
        a.joints_at(0.5, &mut j);
        let hips = j[democap_core::body::joint::HIPS];
        let reach = CLIP_CENTRE_SPREAD_MM + WRAP_HALF_EXTENT_MM;
        assert!(hips.x.abs() <= reach && hips.z.abs() <= reach, "{hips}");
    }
}
