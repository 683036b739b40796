//! Plug-and-play calibration (docs/calibration.md): camera poses from a wand wave, the world
//! frame from an L-frame on the floor, graded and explained; the calibration file; and bump
//! detection during capture.

use std::fmt;

pub mod bump;
pub mod file;
pub mod math;
pub mod objects;
pub mod solve;

/// What went wrong, in words a user can act on.
#[derive(Clone, Debug, PartialEq)]
pub enum CalibError {
    /// The objects or the calibration file is invalid; the text names the key.
    Config(String),
    /// The calibration would be bad; every reason, each with what to do.
    Refused(Vec<String>),
    /// The calibration file belongs to other cameras.
    WrongCameras(String),
}

impl fmt::Display for CalibError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Config(m) => write!(f, "calibration configuration: {m}"),
            Self::Refused(reasons) => {
                write!(f, "calibration refused: {}", reasons.join("; "))
            }
            Self::WrongCameras(m) => write!(f, "calibration is for other cameras: {m}"),
        }
    }
}

impl std::error::Error for CalibError {}
