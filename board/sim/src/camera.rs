//! An image-level simulated D415: renders the IR (Y8) and depth (Z16) frames a real camera
//! would deliver for the body at the camera's own mid-exposure time.
//!
//! Per frame: body capsules and the floor give the depth and IR background; each marker is
//! tested for field of view, range, facing, body occlusion and occlusion by a nearer marker
//! in the image; visible markers become saturated blurred discs in the IR (streaked along
//! their motion during the exposure) with the marker's depth over the disc; then depth noise
//! (surface noise growing with distance squared, a per-marker error, dropped saturated
//! pixels), IR sensor noise, projector speckle, missed markers and ghost reflections.
//! Every parameter is in [`NoiseConfig`]; `docs/simulator.md` gives their sources.

use std::sync::Arc;

use democap_core::body::MARKER_COUNT;
use democap_core::frame::{CameraModel, DepthFrame, FrameSize, IrFrame};
use democap_core::ports::{CameraFrame, CameraSource, FrameMeta, TriggerPulse};
use glam::{Affine3A, Vec2, Vec3};

use crate::SimError;
use crate::body::{self, BodyPose, CAPSULES, Capsule, MARKER_RADIUS_MM, MarkerState};
use crate::config::{CameraConfig, ModeConfig, NoiseConfig};
use crate::geometry::ray_capsule;
use crate::motion::MotionSource;
use crate::rng::Rng;
use crate::trigger::PulseBoard;
use crate::visibility::{MARKER_EDGE_PX, MarkerImage, Visibility, place_markers};

const KIND_NONE: u8 = 0;
const KIND_FLOOR: u8 = 1;
const KIND_BODY: u8 = 2;
/// z-buffer value of a pixel whose depth the camera drops.
const Z_INVALID: f32 = -1.0;
/// Half-size of the room the floor covers, mm.
const FLOOR_HALF_EXTENT_MM: f32 = 3000.0;
/// Readout plus USB transfer after the exposure ends, ns.
const READOUT_NANOS: u64 = 8_000_000;

/// Length of the shared table of standard normal values the per-pixel noise is read from.
pub const NOISE_TABLE_LEN: usize = 1 << 18;

/// A table of N(0, 1) values; per frame each camera reads it from a random offset, which is
/// much cheaper than drawing 400k normals and as good for a detector.
pub fn noise_table(seed: u64) -> Arc<[f32]> {
    let mut rng = Rng::derive(seed, 0x7ab1e);
    (0..NOISE_TABLE_LEN).map(|_| rng.gaussian()).collect()
}

/// What the camera rendered, for scoring the pipeline against the truth.
#[derive(Clone, Debug)]
pub struct CameraTruth {
    pub pulse_index: u64,
    /// Host time of the middle of this camera's exposure.
    pub mid_exposure_nanos: u64,
    /// True marker centres at that time (world, mm).
    pub markers_world_mm: [Vec3; MARKER_COUNT],
    /// In view, in range, facing the camera and not hidden by the body.
    pub geometric_visible: [bool; MARKER_COUNT],
    /// Drawn in the image: geometrically visible, not hidden by a nearer marker's disc,
    /// and not dropped as a missed detection.
    pub drawn: [bool; MARKER_COUNT],
    /// Ghost reflections drawn.
    pub ghosts: u32,
}

impl Default for CameraTruth {
    fn default() -> Self {
        Self {
            pulse_index: 0,
            mid_exposure_nanos: 0,
            markers_world_mm: [Vec3::ZERO; MARKER_COUNT],
            geometric_visible: [false; MARKER_COUNT],
            drawn: [false; MARKER_COUNT],
            ghosts: 0,
        }
    }
}

/// One simulated camera. All buffers are allocated in [`SimCamera::new`]; rendering a frame
/// allocates nothing.
pub struct SimCamera {
    model: CameraModel,
    camera_from_world: Affine3A,
    name: String,
    mode: ModeConfig,
    size: FrameSize,
    noise: NoiseConfig,
    clock_offset_micros: i64,
    clock_drift_ppm: f32,
    frame_counter_offset: u32,
    motion: Arc<dyn MotionSource>,
    pulses: Arc<PulseBoard>,
    last_pulse: Option<u64>,
    delivered_pulse: Option<u64>,
    rng: Rng,
    gauss: Arc<[f32]>,
    background_depth_mm: Vec<f32>,
    background_kind: Vec<u8>,
    speckle: Vec<u8>,
    z_buf: Vec<f32>,
    kind: Vec<u8>,
    ir: Vec<u8>,
    depth: Vec<u16>,
    truth: CameraTruth,
    meta: FrameMeta,
    poses: [BodyPose; 3],
    markers: [[MarkerState; MARKER_COUNT]; 3],
    capsules: [Capsule; CAPSULES.len()],
    images: [MarkerImage; MARKER_COUNT],
}

impl std::fmt::Debug for SimCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimCamera")
            .field("id", &self.model.id())
            .field("name", &self.name)
            .field("last_pulse", &self.last_pulse)
            .finish_non_exhaustive()
    }
}

impl SimCamera {
    #[allow(clippy::too_many_arguments)] // a constructor of a simulated device: all config
    pub fn new(
        model: CameraModel,
        config: &CameraConfig,
        mode: ModeConfig,
        noise: NoiseConfig,
        seed: u64,
        gauss: Arc<[f32]>,
        motion: Arc<dyn MotionSource>,
        pulses: Arc<PulseBoard>,
    ) -> Self {
        let size = model.intrinsics().size;
        let n = size.pixel_count();
        let mut rng = Rng::derive(seed, 0xca3e_0000 + model.id() as u64);
        let mut speckle = vec![0u8; n];
        for s in speckle.iter_mut() {
            if rng.chance(noise.speckle_density) {
                *s = noise.speckle_intensity;
            }
        }
        let mut cam = Self {
            camera_from_world: model.world_from_camera().inverse(),
            model,
            name: config.name.clone(),
            mode,
            size,
            noise,
            clock_offset_micros: config.clock_offset_micros,
            clock_drift_ppm: config.clock_drift_ppm,
            frame_counter_offset: config.frame_counter_offset,
            motion,
            pulses,
            last_pulse: None,
            delivered_pulse: None,
            rng,
            gauss,
            background_depth_mm: vec![0.0; n],
            background_kind: vec![KIND_NONE; n],
            speckle,
            z_buf: vec![0.0; n],
            kind: vec![KIND_NONE; n],
            ir: vec![0; n],
            depth: vec![0; n],
            truth: CameraTruth::default(),
            meta: FrameMeta::default(),
            poses: [BodyPose::default(); 3],
            markers: [[MarkerState::default(); MARKER_COUNT]; 3],
            capsules: [Capsule {
                a: Vec3::ZERO,
                b: Vec3::ZERO,
                radius_mm: 0.0,
            }; CAPSULES.len()],
            images: [MarkerImage::default(); MARKER_COUNT],
        };
        cam.render_background();
        cam
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn model(&self) -> &CameraModel {
        &self.model
    }

    /// What the last rendered frame showed.
    pub fn truth(&self) -> &CameraTruth {
        &self.truth
    }

    /// The floor, seen through each pixel (static).
    fn render_background(&mut self) {
        let k = *self.model.intrinsics();
        let w = self.size.width() as usize;
        let world_from_camera = *self.model.world_from_camera();
        let origin = Vec3::from(world_from_camera.translation);
        for (i, (z, kind)) in self
            .background_depth_mm
            .iter_mut()
            .zip(self.background_kind.iter_mut())
            .enumerate()
        {
            let ray = k.deproject(Vec2::new((i % w) as f32, (i / w) as f32), 1.0);
            let dir_world = world_from_camera.transform_vector3(ray);
            *z = 0.0;
            *kind = KIND_NONE;
            if dir_world.y < -1e-6 {
                // ray.z == 1, so the ray parameter is the camera-frame depth.
                let t = -origin.y / dir_world.y;
                let hit = origin + dir_world * t;
                if hit.x.abs() <= FLOOR_HALF_EXTENT_MM && hit.z.abs() <= FLOOR_HALF_EXTENT_MM {
                    *z = t;
                    *kind = KIND_FLOOR;
                }
            }
        }
    }

    /// Renders the frame of `pulse` into the camera's buffers.
    pub fn render(&mut self, pulse: TriggerPulse) {
        let nz = self.noise;
        let exposure_nanos = nz.exposure_micros as u64 * 1000;
        let jitter_nanos = (self.rng.gaussian() * nz.trigger_jitter_micros * 1000.0) as i64;
        let start = pulse.time_nanos.saturating_add_signed(jitter_nanos);
        let mid = start + exposure_nanos / 2;
        let blur = nz.motion_blur && exposure_nanos > 0;
        self.motion.sample(mid, &mut self.poses[1]);
        body::markers(&self.poses[1], &mut self.markers[1]);
        if blur {
            self.motion.sample(start, &mut self.poses[0]);
            self.motion
                .sample(start + exposure_nanos, &mut self.poses[2]);
            body::markers(&self.poses[0], &mut self.markers[0]);
            body::markers(&self.poses[2], &mut self.markers[2]);
        }
        body::capsules_around(&self.poses[1], &self.markers[1], &mut self.capsules);
        for c in self.capsules.iter_mut() {
            c.a = self.camera_from_world.transform_point3(c.a);
            c.b = self.camera_from_world.transform_point3(c.b);
        }

        self.z_buf.copy_from_slice(&self.background_depth_mm);
        self.kind.copy_from_slice(&self.background_kind);
        self.rasterize_capsules();
        self.place_markers(blur);
        self.draw_marker_depth();

        // Depth noise and quantization.
        let fx = self.model.intrinsics().fx;
        let surface_k = nz.depth_subpixel / (fx * nz.baseline_mm);
        let mask = NOISE_TABLE_LEN - 1;
        let offset = self.rng.below(NOISE_TABLE_LEN as u64) as usize;
        let (min_z, max_z) = (self.mode.min_depth_mm, self.mode.max_depth_mm);
        let units = self.mode.depth_units_mm;
        for (i, (d, &z)) in self.depth.iter_mut().zip(self.z_buf.iter()).enumerate() {
            *d = if z <= 0.0 {
                0
            } else {
                let zn = z + surface_k * z * z * self.gauss[(offset + i) & mask];
                if zn < min_z || zn > max_z {
                    0
                } else {
                    (zn / units).round() as u16
                }
            };
        }

        // IR background, speckle, sensor noise.
        let offset = self.rng.below(NOISE_TABLE_LEN as u64) as usize;
        for (i, (p, &kind)) in self.ir.iter_mut().zip(self.kind.iter()).enumerate() {
            let level = match kind {
                KIND_FLOOR => nz.ir_floor_level,
                KIND_BODY => nz.ir_body_level,
                _ => nz.ir_background_level,
            } as f32;
            let v = level
                + self.speckle[i] as f32
                + nz.ir_noise_sigma * self.gauss[(offset + i) & mask];
            *p = v.clamp(0.0, 255.0) as u8;
        }
        self.draw_marker_ir();
        let ghosts = self.draw_ghosts();

        let device_micros = mid as f64 / 1000.0 * (1.0 + self.clock_drift_ppm as f64 * 1e-6)
            + self.clock_offset_micros as f64;
        self.meta = FrameMeta {
            camera_id: self.model.id(),
            frame_counter: self.frame_counter_offset.wrapping_add(pulse.index as u32),
            mid_exposure_device_micros: device_micros.max(0.0) as u64,
            arrival_nanos: start + exposure_nanos + READOUT_NANOS,
            exposure_micros: nz.exposure_micros,
        };
        self.truth.pulse_index = pulse.index;
        self.truth.mid_exposure_nanos = mid;
        for (t, m) in self
            .truth
            .markers_world_mm
            .iter_mut()
            .zip(self.markers[1].iter())
        {
            *t = m.position_mm;
        }
        self.truth.ghosts = ghosts;
        self.last_pulse = Some(pulse.index);
    }

    fn pixel_bounds(&self, lo: Vec2, hi: Vec2) -> Option<(usize, usize, usize, usize)> {
        let w = self.size.width() as f32;
        let h = self.size.height() as f32;
        if hi.x < 0.0 || hi.y < 0.0 || lo.x > w - 1.0 || lo.y > h - 1.0 {
            return None;
        }
        Some((
            lo.x.max(0.0).floor() as usize,
            lo.y.max(0.0).floor() as usize,
            hi.x.min(w - 1.0).ceil() as usize,
            hi.y.min(h - 1.0).ceil() as usize,
        ))
    }

    fn rasterize_capsules(&mut self) {
        let k = *self.model.intrinsics();
        let w = self.size.width() as usize;
        for ci in 0..self.capsules.len() {
            let c = self.capsules[ci];
            let lo3 = c.a.min(c.b) - Vec3::splat(c.radius_mm);
            let hi3 = c.a.max(c.b) + Vec3::splat(c.radius_mm);
            if lo3.z < 10.0 {
                continue; // touching or behind the camera: not a scene we simulate
            }
            let mut lo = Vec2::splat(f32::INFINITY);
            let mut hi = Vec2::splat(f32::NEG_INFINITY);
            for corner in 0..8 {
                let p = Vec3::new(
                    if corner & 1 == 0 { lo3.x } else { hi3.x },
                    if corner & 2 == 0 { lo3.y } else { hi3.y },
                    if corner & 4 == 0 { lo3.z } else { hi3.z },
                );
                if let Some(px) = k.project(p) {
                    lo = lo.min(px);
                    hi = hi.max(px);
                }
            }
            let Some((x0, y0, x1, y1)) = self.pixel_bounds(lo, hi) else {
                continue;
            };
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let dir = k.deproject(Vec2::new(x as f32, y as f32), 1.0).normalize();
                    if let Some(t) = ray_capsule(dir, c.a, c.b, c.radius_mm) {
                        let z = t * dir.z;
                        let i = y * w + x;
                        let current = self.z_buf[i];
                        if current <= 0.0 || z < current {
                            self.z_buf[i] = z;
                            self.kind[i] = KIND_BODY;
                        }
                    }
                }
            }
        }
    }

    /// Decides which markers the camera sees and where their discs go.
    fn place_markers(&mut self, blur: bool) {
        let blur = blur.then_some((&self.markers[0], &self.markers[2]));
        let mut vis = Visibility {
            geometric_visible: [false; MARKER_COUNT],
            drawn: [false; MARKER_COUNT],
            images: self.images,
        };
        place_markers(
            self.model.intrinsics(),
            &self.camera_from_world,
            &self.mode,
            &self.noise,
            &self.markers[1],
            blur,
            &self.capsules,
            &mut self.rng,
            &mut vis,
        );
        self.truth.geometric_visible = vis.geometric_visible;
        self.truth.drawn = vis.drawn;
        self.images = vis.images;
    }

    fn draw_marker_depth(&mut self) {
        let w = self.size.width() as usize;
        let nz = self.noise;
        for i in 0..MARKER_COUNT {
            if !self.truth.drawn[i] {
                continue;
            }
            let img = self.images[i];
            let z_m = img.depth_mm / 1000.0;
            let bias = nz.marker_depth_sigma_at_1m_mm * z_m * z_m * self.rng.gaussian();
            // Both imagers see the same bright blob, so the depth engine reports one depth
            // (the marker's front surface) over it; some saturated core pixels get none.
            let z_front = img.depth_mm - MARKER_RADIUS_MM + bias;
            let footprint = img.radius_px + 0.5;
            let core = img.radius_px - 0.5;
            for s in 0..img.steps {
                let c = img.centres[s];
                let Some((x0, y0, x1, y1)) =
                    self.pixel_bounds(c - Vec2::splat(footprint), c + Vec2::splat(footprint))
                else {
                    continue;
                };
                for y in y0..=y1 {
                    for x in x0..=x1 {
                        let d = Vec2::new(x as f32, y as f32).distance(c);
                        if d > footprint {
                            continue;
                        }
                        let idx = y * w + x;
                        if self.z_buf[idx] == Z_INVALID {
                            continue;
                        }
                        self.z_buf[idx] =
                            if d <= core && self.rng.chance(nz.marker_invalid_depth_probability) {
                                Z_INVALID
                            } else {
                                z_front
                            };
                        self.kind[idx] = KIND_BODY;
                    }
                }
            }
        }
    }

    fn draw_disc(&mut self, centre: Vec2, radius_px: f32) {
        let w = self.size.width() as usize;
        let reach = radius_px + MARKER_EDGE_PX;
        let Some((x0, y0, x1, y1)) =
            self.pixel_bounds(centre - Vec2::splat(reach), centre + Vec2::splat(reach))
        else {
            return;
        };
        let inner = radius_px - 0.5;
        for y in y0..=y1 {
            for x in x0..=x1 {
                let d = Vec2::new(x as f32, y as f32).distance(centre);
                let v = (255.0 * (1.0 - (d - inner) / MARKER_EDGE_PX)).clamp(0.0, 255.0) as u8;
                let p = &mut self.ir[y * w + x];
                *p = (*p).max(v);
            }
        }
    }

    fn draw_marker_ir(&mut self) {
        for i in 0..MARKER_COUNT {
            if !self.truth.drawn[i] {
                continue;
            }
            let img = self.images[i];
            for s in 0..img.steps {
                self.draw_disc(img.centres[s], img.radius_px);
            }
        }
    }

    /// Reflections off shiny things: bright blobs at random places with whatever depth the
    /// scene has there.
    fn draw_ghosts(&mut self) -> u32 {
        let n = self.rng.poisson(self.noise.ghosts_per_frame);
        let w = self.size.width() as f32;
        let h = self.size.height() as f32;
        for _ in 0..n {
            let c = Vec2::new(self.rng.range(4.0, w - 5.0), self.rng.range(4.0, h - 5.0));
            let r = self.rng.range(1.2, 3.0);
            self.draw_disc(c, r);
        }
        n
    }

    /// The last rendered frame.
    pub fn frame(&self) -> Result<CameraFrame<'_>, SimError> {
        Ok(CameraFrame {
            meta: self.meta,
            ir: IrFrame::new(self.size, &self.ir).map_err(SimError::Frame)?,
            depth: DepthFrame::new(self.size, self.mode.depth_units_mm, &self.depth)
                .map_err(SimError::Frame)?,
        })
    }

    /// Renders the latest pulse on the board if it has not been rendered yet; the next
    /// [`CameraSource::next_frame`] then lends that frame without rendering again.
    pub fn render_latest(&mut self) -> Result<(), SimError> {
        let pulse = self.pulses.latest().ok_or(SimError::NoPulse {
            camera_id: self.model.id(),
        })?;
        if self.last_pulse != Some(pulse.index) {
            self.render(pulse);
        }
        Ok(())
    }
}

impl CameraSource for SimCamera {
    type Error = SimError;

    fn camera_id(&self) -> u8 {
        self.model.id()
    }

    fn intrinsics(&self) -> democap_core::frame::Intrinsics {
        *self.model.intrinsics()
    }

    /// The frame of the latest pulse, once per pulse; rendered here unless
    /// [`SimCamera::render_latest`] already did.
    fn next_frame(&mut self) -> Result<CameraFrame<'_>, SimError> {
        self.render_latest()?;
        if self.delivered_pulse == self.last_pulse {
            return Err(SimError::NoPulse {
                camera_id: self.model.id(),
            });
        }
        self.delivered_pulse = self.last_pulse;
        self.frame()
    }
}
