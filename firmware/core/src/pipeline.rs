//! The per-frame-set stages around the model, composed over caller-owned state:
//! detect every camera -> fuse -> T_N -> render the two views. Decoding runs after the model
//! (see [`crate::decode`]). One [`CloudPipeline`] is allocated at start-up (box it: ~0.5 MB)
//! and reused for every frame set.

use heapless::Vec as HVec;

use crate::detect::{
    DetectError, DetectScratch, DetectStats, DetectorConfig, Observations, detect_markers,
};
use crate::frame::{CameraModel, CaptureVolume, DepthFrame, IrFrame};
use crate::fuse::{FuseStats, FusionConfig, MAX_CLOUD_POINTS, RawCloud, fuse_observations};
use crate::normalize::{Normalization, NormalizationConfig};
use crate::ports::{CameraFrame, CameraSource, Error, ErrorKind};
use crate::render::{RenderScratch, RenderStats, ViewMaps, render_views};

/// Settings of every stage.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PipelineConfig {
    pub detector: DetectorConfig,
    pub fusion: FusionConfig,
    pub normalization: NormalizationConfig,
}

/// What happened to one camera's frames in a frame set.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum CameraOutcome {
    /// No frames from this camera slot.
    #[default]
    Absent,
    Detected(DetectStats),
    /// The frames failed the checks (wrong size, bad config); the others were still used.
    Failed(DetectError),
    /// The camera delivered nothing (timeout, gone, corrupt frame).
    Unavailable(ErrorKind),
}

/// What happened to one frame set.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameSetStats {
    /// Per camera slot (by position in the input list).
    pub cameras: [CameraOutcome; 8],
    pub fuse: FuseStats,
    pub render: RenderStats,
    /// The cloud was empty (nothing seen): no T_N, the views are all background.
    pub empty: bool,
}

/// One camera's contribution to a frame set.
#[derive(Clone, Copy, Debug)]
pub struct CameraInput<'a> {
    pub camera: &'a CameraModel,
    pub ir: IrFrame<'a>,
    pub depth: DepthFrame<'a>,
}

/// The state of the stages around the model.
#[derive(Debug)]
pub struct CloudPipeline {
    pub config: PipelineConfig,
    pub volume: CaptureVolume,
    detect_scratch: DetectScratch,
    render_scratch: RenderScratch,
    observations: Observations,
    cloud: RawCloud,
    normalized: HVec<glam::Vec3, MAX_CLOUD_POINTS>,
    normalization: Option<Normalization>,
    views: ViewMaps,
    /// Per camera id: the centre (world mm) of the camera that took part in the last set.
    camera_centres_world_mm: [Option<glam::Vec3>; crate::refine::MAX_CAMERAS],
}

impl CloudPipeline {
    pub fn new(config: PipelineConfig, volume: CaptureVolume) -> Self {
        Self {
            config,
            volume,
            detect_scratch: DetectScratch::new(),
            render_scratch: RenderScratch::new(),
            observations: Observations::new(),
            cloud: RawCloud::new(),
            normalized: HVec::new(),
            normalization: None,
            views: ViewMaps::new(),
            camera_centres_world_mm: [None; crate::refine::MAX_CAMERAS],
        }
    }

    /// Runs detection on each camera's frames (at most 8), fuses, normalizes and renders.
    /// A camera whose frames fail the checks is marked [`CameraOutcome::Failed`] in the
    /// stats; the other cameras' observations are still fused.
    pub fn process(&mut self, inputs: &[CameraInput<'_>]) -> FrameSetStats {
        let mut stats = FrameSetStats::default();
        self.observations.clear();
        self.camera_centres_world_mm =
            crate::refine::camera_centres(inputs.iter().take(8).map(|i| i.camera));
        for (slot, input) in inputs.iter().enumerate().take(8) {
            stats.cameras[slot] = match detect_markers(
                &input.ir,
                &input.depth,
                input.camera,
                &self.volume,
                &self.config.detector,
                &mut self.detect_scratch,
                &mut self.observations,
            ) {
                Ok(s) => CameraOutcome::Detected(s),
                Err(e) => CameraOutcome::Failed(e),
            };
        }
        stats.fuse = fuse_observations(
            self.observations.as_slice(),
            &self.config.fusion,
            &mut self.cloud,
        );
        self.normalize_and_render(&mut stats);
        stats
    }

    /// Takes the next frame of each camera (`models[i]` is camera `i`'s calibration) and
    /// processes the set. A camera that delivers nothing is marked
    /// [`CameraOutcome::Unavailable`] and the set goes on without it.
    pub fn capture_and_process<C: CameraSource>(
        &mut self,
        cameras: &mut [C],
        models: &[CameraModel],
    ) -> FrameSetStats {
        let mut frames: HVec<(usize, CameraFrame<'_>), 8> = HVec::new();
        let mut unavailable = [None; 8];
        for (slot, cam) in cameras.iter_mut().enumerate().take(8) {
            match cam.next_frame() {
                // Capacity 8 and at most 8 cameras: cannot fail.
                Ok(f) => {
                    let _ = frames.push((slot, f));
                }
                Err(e) => unavailable[slot] = Some(e.kind()),
            }
        }
        let mut inputs: HVec<CameraInput<'_>, 8> = HVec::new();
        let mut slots = [0usize; 8];
        for (slot, f) in frames.iter() {
            let Some(camera) = models.get(*slot) else {
                unavailable[*slot] = Some(ErrorKind::Other);
                continue;
            };
            slots[inputs.len()] = *slot;
            let _ = inputs.push(CameraInput {
                camera,
                ir: f.ir,
                depth: f.depth,
            });
        }
        let by_input = self.process(&inputs);
        let mut stats = by_input;
        stats.cameras = [CameraOutcome::Absent; 8];
        for (i, outcome) in by_input.cameras.iter().take(inputs.len()).enumerate() {
            stats.cameras[slots[i]] = *outcome;
        }
        for (slot, kind) in unavailable.iter().enumerate() {
            if let Some(kind) = kind {
                stats.cameras[slot] = CameraOutcome::Unavailable(*kind);
            }
        }
        stats
    }

    /// T_N and the views of the current cloud (also for clouds set with [`Self::cloud_mut`]).
    pub fn normalize_and_render(&mut self, stats: &mut FrameSetStats) {
        self.normalized.clear();
        // Empty is the only error possible here (fusion emits finite points, the config is
        // validated on use); either way the views stay background and the set is flagged.
        self.normalization = Normalization::from_points(
            self.cloud.points().iter().map(|p| p.position_world_mm),
            &self.config.normalization,
        )
        .ok();
        stats.empty = self.normalization.is_none();
        if let Some(n) = self.normalization {
            for p in self.cloud.points() {
                // Capacity equals the cloud's: cannot fail.
                let _ = self.normalized.push(n.normalize(p.position_world_mm));
            }
        }
        stats.render = render_views(&self.normalized, &mut self.render_scratch, &mut self.views);
    }

    pub fn observations(&self) -> &Observations {
        &self.observations
    }

    /// Per camera id, the centre of each camera of the last frame set (world mm): where its
    /// points' rays start (`crate::refine`).
    pub fn camera_centres_world_mm(&self) -> &[Option<glam::Vec3>; crate::refine::MAX_CAMERAS] {
        &self.camera_centres_world_mm
    }

    pub fn cloud(&self) -> &RawCloud {
        &self.cloud
    }

    pub fn cloud_mut(&mut self) -> &mut RawCloud {
        &mut self.cloud
    }

    /// T_N of the last frame set (`None` when its cloud was empty).
    pub fn normalization(&self) -> Option<&Normalization> {
        self.normalization.as_ref()
    }

    pub fn views(&self) -> &ViewMaps {
        &self.views
    }
}
