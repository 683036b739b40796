//! The point-level capture simulator: the fast path for training data. From the true
//! markers and the body it gives, per camera, the observations the image-level rig plus the
//! detector would give (same visibility model, see [`crate::visibility`]; the detector's
//! error model: the marker depth error and the median-filtered surface noise along the
//! optical axis, a small centroid error), missed markers and ghosts; fusion then gives the
//! raw cloud. `tests/tests/point_vs_image.rs` checks it against the image-level path.

use democap_core::body::MARKER_COUNT;
use democap_core::detect::{Observation, Observations};
use democap_core::frame::{CameraModel, CaptureVolume};
use glam::{Affine3A, Vec2, Vec3};

use crate::SimError;
use crate::body::{self, BodyPose, CAPSULES, Capsule, MarkerState};
use crate::config::{ModeConfig, NoiseConfig, RigConfig};
use crate::geometry::ray_capsule;
use crate::rng::Rng;
use crate::visibility::{Visibility, place_markers};

/// The detector's median over a blob's pixels leaves this share of the per-pixel surface
/// noise (median of ~15-30 pixels: about 1.25 / sqrt(n)).
const SURFACE_NOISE_AFTER_MEDIAN: f32 = 0.3;
/// Standard deviation of a detected centroid, px.
const CENTROID_SIGMA_PX: f32 = 0.05;
/// Half-size of the room the floor covers, mm (as the image-level rig).
const FLOOR_HALF_EXTENT_MM: f32 = 3000.0;

/// What the point-level simulator saw in one frame set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointTruth {
    /// Bit c set when camera c observed the marker.
    pub seen_by: [u8; MARKER_COUNT],
    pub ghosts: u32,
}

impl Default for PointTruth {
    fn default() -> Self {
        Self {
            seen_by: [0; MARKER_COUNT],
            ghosts: 0,
        }
    }
}

/// The rig's cameras, observing bodies without rendering images.
#[derive(Debug)]
pub struct PointSim {
    cameras: Vec<(CameraModel, Affine3A)>,
    mode: ModeConfig,
    noise: NoiseConfig,
    volume: CaptureVolume,
    rng: Rng,
    markers: [MarkerState; MARKER_COUNT],
    capsules: [Capsule; CAPSULES.len()],
    capsules_camera: [Capsule; CAPSULES.len()],
    visibility: Visibility,
}

impl PointSim {
    pub fn new(config: &RigConfig, seed: u64) -> Result<Self, SimError> {
        config.validate()?;
        let mut cameras = Vec::new();
        for i in 0..config.cameras.len() {
            let m = config.camera_model(i)?;
            cameras.push((m, m.world_from_camera().inverse()));
        }
        let zero = Capsule {
            a: Vec3::ZERO,
            b: Vec3::ZERO,
            radius_mm: 0.0,
        };
        Ok(Self {
            cameras,
            mode: config.mode,
            noise: config.noise,
            volume: config.capture_volume()?,
            rng: Rng::derive(seed, 0x9011),
            markers: [MarkerState::default(); MARKER_COUNT],
            capsules: [zero; CAPSULES.len()],
            capsules_camera: [zero; CAPSULES.len()],
            visibility: Visibility::default(),
        })
    }

    /// The cameras' models.
    pub fn camera_models(&self) -> impl Iterator<Item = &CameraModel> {
        self.cameras.iter().map(|(m, _)| m)
    }

    /// The true marker centres of the last observed pose.
    pub fn markers(&self) -> &[MarkerState; MARKER_COUNT] {
        &self.markers
    }

    /// Observes `pose` with every camera, appending to `out`; `cameras` masks which cameras
    /// take part (bit c = camera slot c), for training with a camera dropped.
    pub fn observe(&mut self, pose: &BodyPose, cameras: u8, out: &mut Observations) -> PointTruth {
        body::markers(pose, &mut self.markers);
        self.observe_current(pose, cameras, out)
    }

    /// As [`Self::observe`] for given markers (real ones, e.g. Vicon data); a marker with a
    /// non-finite position is missing and never observed.
    pub fn observe_markers(
        &mut self,
        pose: &BodyPose,
        markers: &[MarkerState; MARKER_COUNT],
        cameras: u8,
        out: &mut Observations,
    ) -> PointTruth {
        self.markers = *markers;
        self.observe_current(pose, cameras, out)
    }

    fn observe_current(
        &mut self,
        pose: &BodyPose,
        cameras: u8,
        out: &mut Observations,
    ) -> PointTruth {
        let mut truth = PointTruth::default();
        body::capsules_around(pose, &self.markers, &mut self.capsules);
        let nz = self.noise;
        for slot in 0..self.cameras.len() {
            if cameras & (1 << slot) == 0 {
                continue;
            }
            let (model, camera_from_world) = self.cameras[slot];
            for (c, w) in self.capsules_camera.iter_mut().zip(self.capsules.iter()) {
                *c = Capsule {
                    a: camera_from_world.transform_point3(w.a),
                    b: camera_from_world.transform_point3(w.b),
                    radius_mm: w.radius_mm,
                };
            }
            let k = *model.intrinsics();
            place_markers(
                &k,
                &camera_from_world,
                &self.mode,
                &nz,
                &self.markers,
                None,
                &self.capsules_camera,
                &mut self.rng,
                &mut self.visibility,
            );
            let surface_k = nz.depth_subpixel / (k.fx * nz.baseline_mm);
            for i in 0..MARKER_COUNT {
                if !self.visibility.drawn[i] {
                    continue;
                }
                let img = self.visibility.images[i];
                let z = img.depth_mm;
                let z_m = z / 1000.0;
                let depth = z
                    + nz.marker_depth_sigma_at_1m_mm * z_m * z_m * self.rng.gaussian()
                    + SURFACE_NOISE_AFTER_MEDIAN * surface_k * z * z * self.rng.gaussian();
                let sigma_px = if nz.ir_noise_sigma > 0.0 {
                    CENTROID_SIGMA_PX
                } else {
                    0.0
                };
                let px =
                    img.centres[0] + Vec2::new(self.rng.gaussian(), self.rng.gaussian()) * sigma_px;
                if self.push(&model, px, depth, out) {
                    truth.seen_by[i] |= 1 << model.id();
                }
            }
            let ghosts = self.rng.poisson(nz.ghosts_per_frame);
            for _ in 0..ghosts {
                let w = k.size.width() as f32;
                let h = k.size.height() as f32;
                let px = Vec2::new(self.rng.range(4.0, w - 5.0), self.rng.range(4.0, h - 5.0));
                let Some(z) = self.scene_depth_mm(&model, px) else {
                    continue;
                };
                let depth =
                    z + SURFACE_NOISE_AFTER_MEDIAN * surface_k * z * z * self.rng.gaussian();
                if self.push(&model, px, depth, out) {
                    truth.ghosts += 1;
                }
            }
        }
        truth
    }

    /// Depth along the optical axis of the first surface (body or floor) behind a pixel.
    fn scene_depth_mm(&self, model: &CameraModel, px: Vec2) -> Option<f32> {
        let k = model.intrinsics();
        let ray = k.deproject(px, 1.0);
        let dir = ray.normalize();
        let mut best: Option<f32> = None;
        for c in &self.capsules_camera {
            if let Some(t) = ray_capsule(dir, c.a, c.b, c.radius_mm) {
                let z = t * dir.z;
                if best.is_none_or(|b| z < b) {
                    best = Some(z);
                }
            }
        }
        let world_from_camera = model.world_from_camera();
        let origin = Vec3::from(world_from_camera.translation);
        let dir_world = world_from_camera.transform_vector3(ray);
        if dir_world.y < -1e-6 {
            let t = -origin.y / dir_world.y;
            let hit = origin + dir_world * t;
            if hit.x.abs() <= FLOOR_HALF_EXTENT_MM
                && hit.z.abs() <= FLOOR_HALF_EXTENT_MM
                && best.is_none_or(|b| t < b)
            {
                best = Some(t);
            }
        }
        best.filter(|z| *z >= self.mode.min_depth_mm && *z <= self.mode.max_depth_mm)
    }

    /// Deprojects and box-filters one detection as the detector does.
    fn push(&self, model: &CameraModel, px: Vec2, depth_mm: f32, out: &mut Observations) -> bool {
        if depth_mm < self.mode.min_depth_mm || depth_mm > self.mode.max_depth_mm {
            return false;
        }
        let p = model
            .world_from_camera()
            .transform_point3(model.intrinsics().deproject(px, depth_mm));
        if !self.volume.contains(p) {
            return false;
        }
        out.push(Observation {
            camera_id: model.id(),
            position_world_mm: p,
            centroid_px: px,
            depth_mm,
            area_px: 0,
            peak_intensity: 255,
        })
    }
}
