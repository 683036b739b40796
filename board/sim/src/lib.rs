//! democap's simulated capture rig: a first-class product, not a test double. It implements
//! the same port traits as the real D415s, GPIO trigger and clock (`democap_core::ports`),
//! and drives tests, benchmarks, dataset generation and the default `democap run`.
//!
//! - [`config`]: the rig description (TOML) and every noise parameter;
//! - [`body`], [`motion`]: bodies with the 53-marker layout and how they move;
//! - [`camera`]: the image-level D415 (IR + depth + metadata);
//! - [`trigger`]: the simulated trigger and clock;
//! - [`eval`]: scoring a cloud against the truth.
//!
//! Deterministic: the same rig file, seed and motion give the same frames.

use std::fmt;
use std::sync::Arc;

use democap_core::frame::{CameraModel, CaptureVolume, FrameError};
use democap_core::ports::{Error, ErrorKind};

pub mod body;
pub mod bvh;
pub mod camera;
pub mod clip;
pub mod config;
pub mod eval;
pub mod geometry;
pub mod led;
pub mod markers_file;
pub mod motion;
pub mod placement;
mod placement_table;
pub mod points;
pub mod props;
pub mod rng;
pub mod subject;
pub mod trigger;
pub mod visibility;

pub use camera::{CameraTruth, SimCamera};
pub use config::{NoiseConfig, RigConfig};
pub use led::{LedRecord, SimLed};
pub use motion::{MotionSource, ProceduralWalk, StandingPose};
pub use trigger::{PulseBoard, SimClock, SimTrigger};

/// Errors of the simulated rig.
#[derive(Clone, Debug, PartialEq)]
pub enum SimError {
    /// The rig description is invalid; the text names the key.
    Config(String),
    /// The camera has no new pulse to expose for.
    NoPulse { camera_id: u8 },
    /// A rendered frame failed the core's checks (a simulator bug).
    Frame(FrameError),
}

impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Config(m) => write!(f, "rig configuration: {m}"),
            Self::NoPulse { camera_id } => {
                write!(f, "simulated camera {camera_id}: no new trigger pulse")
            }
            Self::Frame(e) => write!(f, "simulated frame: {e}"),
        }
    }
}

impl std::error::Error for SimError {}

impl Error for SimError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Config(_) => ErrorKind::Other,
            Self::NoPulse { .. } => ErrorKind::Timeout,
            Self::Frame(_) => ErrorKind::BadFrame,
        }
    }
}

/// A whole simulated rig: cameras, trigger and clock wired together.
#[derive(Debug)]
pub struct SimRig {
    pub cameras: Vec<SimCamera>,
    pub trigger: SimTrigger,
    pub clock: SimClock,
    pub volume: CaptureVolume,
    pub config: RigConfig,
    motion: Arc<dyn MotionSource>,
}

impl fmt::Debug for dyn MotionSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("MotionSource")
    }
}

impl SimRig {
    pub fn new(config: RigConfig, motion: Arc<dyn MotionSource>) -> Result<Self, SimError> {
        config.validate()?;
        let clock = SimClock::new();
        let board = Arc::new(PulseBoard::default());
        let gauss = camera::noise_table(config.seed);
        let mut cameras = Vec::with_capacity(config.cameras.len());
        for (i, c) in config.cameras.iter().enumerate() {
            cameras.push(SimCamera::new(
                config.camera_model(i)?,
                c,
                config.mode,
                config.noise,
                config.seed,
                gauss.clone(),
                motion.clone(),
                board.clone(),
            ));
        }
        Ok(Self {
            trigger: SimTrigger::new(config.frame_rate_hz, clock.clone(), board),
            volume: config.capture_volume()?,
            cameras,
            clock,
            config,
            motion,
        })
    }

    pub fn camera_models(&self) -> Vec<CameraModel> {
        self.cameras.iter().map(|c| *c.model()).collect()
    }

    pub fn motion(&self) -> &Arc<dyn MotionSource> {
        &self.motion
    }

    /// Markers drawn by at least one camera in the last frame set.
    pub fn observable(&self) -> [bool; democap_core::body::MARKER_COUNT] {
        let mut any = [false; democap_core::body::MARKER_COUNT];
        for c in &self.cameras {
            for (a, d) in any.iter_mut().zip(c.truth().drawn.iter()) {
                *a |= *d;
            }
        }
        any
    }
}
