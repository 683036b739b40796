//! The rig description (TOML): camera mode, camera placement, capture volume, noise.
//! Unknown keys are rejected, and every check names the key it failed on.

use democap_core::frame::{CameraModel, CaptureVolume, FrameSize, Intrinsics};
use glam::{Affine3A, Mat3, Quat, Vec3};
use serde::Deserialize;

use crate::SimError;

/// The rig shipped with democap: four D415s in a cross on a 4 m circle.
pub const DEFAULT_RIG_TOML: &str = include_str!("../rigs/cross4.toml");

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RigConfig {
    pub frame_rate_hz: f32,
    pub seed: u64,
    pub mode: ModeConfig,
    pub volume: VolumeConfig,
    pub cameras: Vec<CameraConfig>,
    #[serde(default)]
    pub noise: NoiseConfig,
}

/// The stream mode all cameras use, with the rectified intrinsics of that mode.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModeConfig {
    pub width: u16,
    pub height: u16,
    pub fx: f32,
    pub fy: f32,
    pub ppx: f32,
    pub ppy: f32,
    /// Millimetres per depth unit (D415 default 1.0).
    pub depth_units_mm: f32,
    /// The depth range the camera reports; outside it depth is 0.
    pub min_depth_mm: f32,
    pub max_depth_mm: f32,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct VolumeConfig {
    pub min_mm: [f32; 3],
    pub max_mm: [f32; 3],
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub id: u8,
    pub name: String,
    pub position_mm: [f32; 3],
    pub look_at_mm: [f32; 3],
    /// Rotation about the optical axis; 90 mounts the camera in portrait so a standing
    /// person fits the 65-degree axis.
    #[serde(default)]
    pub roll_deg: f32,
    /// Offset of the camera's clock from the host's, microseconds.
    #[serde(default)]
    pub clock_offset_micros: i64,
    /// Drift of the camera's clock, parts per million.
    #[serde(default)]
    pub clock_drift_ppm: f32,
    /// The hardware frame counter's value at the first pulse.
    #[serde(default)]
    pub frame_counter_offset: u32,
}

/// Every noise source of the simulator. `docs/simulator.md` gives the source of each default.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// IR level where no surface is in range.
    pub ir_background_level: u8,
    pub ir_floor_level: u8,
    pub ir_body_level: u8,
    /// Gaussian sensor noise of the IR image, grey levels.
    pub ir_noise_sigma: f32,
    /// Share of pixels lit by a projector dot, and how much brighter they are.
    pub speckle_density: f32,
    pub speckle_intensity: u8,
    /// A retro-reflective marker's saturated disc is this much larger than its geometric
    /// image (blooming).
    pub marker_bloom: f32,
    /// Smallest saturated radius of a marker, pixels.
    pub marker_min_radius_px: f32,
    /// Stereo sub-pixel accuracy of the depth engine, pixels (surface depth noise).
    pub depth_subpixel: f32,
    /// Stereo baseline, mm.
    pub baseline_mm: f32,
    /// Standard deviation of a marker's depth error at 1 m, mm; it grows with distance
    /// squared.
    pub marker_depth_sigma_at_1m_mm: f32,
    /// Probability that a pixel of a marker's saturated core has no depth.
    pub marker_invalid_depth_probability: f32,
    /// Markers seen at more than this angle from their normal are not seen.
    pub marker_max_view_angle_deg: f32,
    /// Probability that a visible marker is missed by a camera in a frame.
    pub miss_probability: f32,
    /// Mean number of ghost reflections per camera and frame.
    pub ghosts_per_frame: f32,
    /// Exposure time; markers moving during it are blurred.
    pub exposure_micros: u32,
    pub motion_blur: bool,
    /// Standard deviation of each camera's exposure start around the pulse, microseconds.
    pub trigger_jitter_micros: f32,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            ir_background_level: 12,
            ir_floor_level: 45,
            ir_body_level: 90,
            ir_noise_sigma: 3.0,
            speckle_density: 0.04,
            speckle_intensity: 45,
            marker_bloom: 1.3,
            marker_min_radius_px: 1.2,
            depth_subpixel: 0.08,
            baseline_mm: 55.0,
            marker_depth_sigma_at_1m_mm: 16.7,
            marker_invalid_depth_probability: 0.5,
            marker_max_view_angle_deg: 80.0,
            miss_probability: 0.03,
            ghosts_per_frame: 0.2,
            exposure_micros: 1500,
            motion_blur: true,
            trigger_jitter_micros: 20.0,
        }
    }
}

impl NoiseConfig {
    /// No noise, no misses, no ghosts, no blur, no jitter; the image levels stay.
    pub fn off() -> Self {
        Self {
            ir_noise_sigma: 0.0,
            speckle_density: 0.0,
            depth_subpixel: 0.0,
            marker_depth_sigma_at_1m_mm: 0.0,
            marker_invalid_depth_probability: 0.0,
            miss_probability: 0.0,
            ghosts_per_frame: 0.0,
            motion_blur: false,
            trigger_jitter_micros: 0.0,
            ..Self::default()
        }
    }

    fn validate(&self) -> Result<(), SimError> {
        let probs = [
            ("noise.speckle_density", self.speckle_density),
            (
                "noise.marker_invalid_depth_probability",
                self.marker_invalid_depth_probability,
            ),
            ("noise.miss_probability", self.miss_probability),
        ];
        for (key, p) in probs {
            if !(0.0..=1.0).contains(&p) {
                return Err(SimError::Config(format!("{key} = {p} is not in [0, 1]")));
            }
        }
        let non_negative = [
            ("noise.ir_noise_sigma", self.ir_noise_sigma),
            ("noise.depth_subpixel", self.depth_subpixel),
            (
                "noise.marker_depth_sigma_at_1m_mm",
                self.marker_depth_sigma_at_1m_mm,
            ),
            ("noise.ghosts_per_frame", self.ghosts_per_frame),
            ("noise.trigger_jitter_micros", self.trigger_jitter_micros),
            ("noise.marker_min_radius_px", self.marker_min_radius_px),
        ];
        for (key, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(SimError::Config(format!("{key} = {v} must be >= 0")));
            }
        }
        if !(self.marker_bloom.is_finite() && self.marker_bloom >= 1.0) {
            return Err(SimError::Config(format!(
                "noise.marker_bloom = {} must be >= 1",
                self.marker_bloom
            )));
        }
        if !(self.baseline_mm.is_finite() && self.baseline_mm > 0.0) {
            return Err(SimError::Config("noise.baseline_mm must be > 0".into()));
        }
        if !(0.0..90.0).contains(&self.marker_max_view_angle_deg) {
            return Err(SimError::Config(
                "noise.marker_max_view_angle_deg must be in [0, 90)".into(),
            ));
        }
        if self.ghosts_per_frame > 50.0 {
            return Err(SimError::Config(
                "noise.ghosts_per_frame must be at most 50".into(),
            ));
        }
        Ok(())
    }
}

impl RigConfig {
    /// The shipped rig.
    pub fn default_rig() -> Result<Self, SimError> {
        Self::from_toml(DEFAULT_RIG_TOML)
    }

    /// Parses and validates a rig description.
    pub fn from_toml(text: &str) -> Result<Self, SimError> {
        let cfg: RigConfig = toml::from_str(text).map_err(|e| SimError::Config(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), SimError> {
        if !(self.frame_rate_hz.is_finite()
            && self.frame_rate_hz > 0.0
            && self.frame_rate_hz <= 300.0)
        {
            return Err(SimError::Config(format!(
                "frame_rate_hz = {} must be in (0, 300]",
                self.frame_rate_hz
            )));
        }
        self.intrinsics()?;
        let m = &self.mode;
        if !(m.depth_units_mm.is_finite() && m.depth_units_mm > 0.0) {
            return Err(SimError::Config("mode.depth_units_mm must be > 0".into()));
        }
        if !(m.min_depth_mm > 0.0 && m.min_depth_mm < m.max_depth_mm && m.max_depth_mm.is_finite())
        {
            return Err(SimError::Config(
                "mode.min_depth_mm and mode.max_depth_mm need 0 < min < max".into(),
            ));
        }
        if m.max_depth_mm / m.depth_units_mm > u16::MAX as f32 {
            return Err(SimError::Config(
                "mode.max_depth_mm does not fit 16-bit depth at mode.depth_units_mm".into(),
            ));
        }
        self.capture_volume()?;
        if self.cameras.is_empty() || self.cameras.len() > 8 {
            return Err(SimError::Config(format!(
                "cameras: {} given, 1 to 8 supported",
                self.cameras.len()
            )));
        }
        let mut seen = 0u8;
        for (i, c) in self.cameras.iter().enumerate() {
            if c.id >= 8 {
                return Err(SimError::Config(format!(
                    "cameras[{i}].id = {} must be below 8",
                    c.id
                )));
            }
            if seen & (1 << c.id) != 0 {
                return Err(SimError::Config(format!(
                    "cameras[{i}].id = {} is used twice",
                    c.id
                )));
            }
            seen |= 1 << c.id;
            self.camera_model(i)?;
        }
        self.noise.validate()
    }

    pub fn frame_size(&self) -> Result<FrameSize, SimError> {
        FrameSize::new(self.mode.width, self.mode.height)
            .map_err(|e| SimError::Config(format!("mode.width/height: {e}")))
    }

    pub fn intrinsics(&self) -> Result<Intrinsics, SimError> {
        let k = Intrinsics {
            size: self.frame_size()?,
            fx: self.mode.fx,
            fy: self.mode.fy,
            ppx: self.mode.ppx,
            ppy: self.mode.ppy,
        };
        k.validate()
            .map_err(|e| SimError::Config(format!("mode: {e}")))?;
        Ok(k)
    }

    pub fn capture_volume(&self) -> Result<CaptureVolume, SimError> {
        CaptureVolume::new(self.volume.min_mm.into(), self.volume.max_mm.into())
            .map_err(|e| SimError::Config(format!("volume: {e}")))
    }

    /// Camera `index`'s model: pose from position, look-at point and roll.
    pub fn camera_model(&self, index: usize) -> Result<CameraModel, SimError> {
        let c = self
            .cameras
            .get(index)
            .ok_or_else(|| SimError::Config(format!("cameras[{index}] does not exist")))?;
        let pos = Vec3::from(c.position_mm);
        let target = Vec3::from(c.look_at_mm);
        let key = format!("cameras[{index}]");
        let forward = (target - pos).try_normalize().ok_or_else(|| {
            SimError::Config(format!("{key}.look_at_mm must differ from position_mm"))
        })?;
        let right = forward
            .cross(Vec3::Y)
            .try_normalize()
            .ok_or_else(|| SimError::Config(format!("{key} looks straight up or down; tilt it")))?;
        if !c.roll_deg.is_finite() {
            return Err(SimError::Config(format!("{key}.roll_deg must be finite")));
        }
        let down = forward.cross(right);
        let roll = Quat::from_axis_angle(forward, c.roll_deg.to_radians());
        let rotation = Mat3::from_cols(roll * right, roll * down, forward);
        let world_from_camera = Affine3A::from_mat3_translation(rotation, pos);
        CameraModel::new(c.id, self.intrinsics()?, world_from_camera)
            .map_err(|e| SimError::Config(format!("{key}: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_rig_parses_and_cameras_look_at_the_centre() {
        let rig = RigConfig::default_rig().unwrap();
        assert_eq!(rig.cameras.len(), 4);
        for i in 0..4 {
            let m = rig.camera_model(i).unwrap();
            let centre = Vec3::new(0.0, 900.0, 0.0);
            let p = m.world_from_camera().inverse().transform_point3(centre);
            let px = m.intrinsics().project(p).unwrap();
            assert!((px.x - rig.mode.ppx).abs() < 1.0 && (px.y - rig.mode.ppy).abs() < 1.0);
            // Portrait: world up runs along the image's long (x) axis.
            let head = m
                .intrinsics()
                .project(
                    m.world_from_camera()
                        .inverse()
                        .transform_point3(centre + Vec3::Y * 500.0),
                )
                .unwrap();
            assert!(
                (head.x - px.x).abs() > 100.0,
                "camera {i} is not in portrait"
            );
        }
    }

    #[test]
    fn bad_configs_name_the_key() {
        let base = DEFAULT_RIG_TOML;
        let unknown = format!("{base}\n[extra]\nfoo = 1\n");
        let e = RigConfig::from_toml(&unknown).unwrap_err().to_string();
        assert!(e.contains("extra"), "{e}");
        let bad_rate = base.replace("frame_rate_hz = 30", "frame_rate_hz = -1");
        let e = RigConfig::from_toml(&bad_rate).unwrap_err().to_string();
        assert!(e.contains("frame_rate_hz"), "{e}");
        let same = base.replace("look_at_mm = [0, 900, 0]", "look_at_mm = [0, 1800, 2000]");
        let e = RigConfig::from_toml(&same).unwrap_err().to_string();
        assert!(e.contains("cameras[0].look_at_mm"), "{e}");
        let typo = base.replace("roll_deg = 90", "rol_deg = 90");
        let e = RigConfig::from_toml(&typo).unwrap_err().to_string();
        assert!(e.contains("rol_deg"), "{e}");
        let dup = base.replace("id = 1", "id = 0");
        let e = RigConfig::from_toml(&dup).unwrap_err().to_string();
        assert!(e.contains("used twice"), "{e}");
        let prob = format!("{base}\n[noise]\nmiss_probability = 1.5\n");
        let e = RigConfig::from_toml(&prob).unwrap_err().to_string();
        assert!(e.contains("noise.miss_probability"), "{e}");
    }
}
