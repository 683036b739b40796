//! The calibration file (TOML): per camera `world_from_camera`, the intrinsics used,
//! residuals, sample counts, coverage and grade; the date and the camera serials.

use democap_core::frame::{CameraModel, FrameSize, Intrinsics};
use glam::{Affine3A, DAffine3, DMat3, DVec3, Mat3};
use serde::{Deserialize, Serialize};

use crate::CalibError;
use crate::solve::Solution;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraEntry {
    pub id: u8,
    pub serial: String,
    /// Rows of the rotation of `world_from_camera`.
    pub rotation: [[f64; 3]; 3],
    /// The camera centre in the world frame, mm.
    pub translation_mm: [f64; 3],
    pub width: u16,
    pub height: u16,
    pub fx: f32,
    pub fy: f32,
    pub ppx: f32,
    pub ppy: f32,
    pub residual_px: f64,
    pub residual_mm: f64,
    pub samples: usize,
    pub covered_cells: usize,
    pub grade: String,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    pub format: u32,
    /// When it was made (ISO 8601, UTC).
    pub date: String,
    pub reference_camera: u8,
    pub wand_length_rms_mm: f64,
    pub camera: Vec<CameraEntry>,
}

impl CalibrationFile {
    pub fn from_solution(s: &Solution, date: &str) -> Self {
        Self {
            format: 1,
            date: date.to_string(),
            reference_camera: s.reference_camera,
            wand_length_rms_mm: s.wand_length_rms_mm,
            camera: s
                .cameras
                .iter()
                .map(|c| {
                    let m = c.world_from_camera.matrix3;
                    CameraEntry {
                        id: c.id,
                        serial: c.serial.clone(),
                        rotation: [
                            m.row(0).to_array(),
                            m.row(1).to_array(),
                            m.row(2).to_array(),
                        ],
                        translation_mm: c.world_from_camera.translation.to_array(),
                        width: c.intrinsics.size.width(),
                        height: c.intrinsics.size.height(),
                        fx: c.intrinsics.fx,
                        fy: c.intrinsics.fy,
                        ppx: c.intrinsics.ppx,
                        ppy: c.intrinsics.ppy,
                        residual_px: c.residual_px,
                        residual_mm: c.residual_mm,
                        samples: c.samples,
                        covered_cells: c.covered_cells,
                        grade: c.grade().to_string(),
                    }
                })
                .collect(),
        }
    }

    pub fn to_toml(&self) -> Result<String, CalibError> {
        toml::to_string(self).map_err(|e| CalibError::Config(format!("cannot write: {e}")))
    }

    /// Parses and checks a file: every pose a rigid transform, intrinsics valid.
    pub fn from_toml(text: &str) -> Result<Self, CalibError> {
        let f: CalibrationFile = toml::from_str(text)
            .map_err(|e| CalibError::Config(format!("not a democap calibration file: {e}")))?;
        if f.format != 1 {
            return Err(CalibError::Config(format!(
                "format {} is not supported (1)",
                f.format
            )));
        }
        if f.camera.is_empty() {
            return Err(CalibError::Config("no [[camera]] entries".into()));
        }
        for c in &f.camera {
            c.model()
                .map_err(|e| CalibError::Config(format!("camera {}: {e}", c.id)))?;
        }
        Ok(f)
    }

    /// Fails naming the difference when the connected cameras are not the calibrated ones.
    pub fn check_serials(&self, connected: &[(u8, &str)]) -> Result<(), CalibError> {
        for (id, serial) in connected {
            match self.camera.iter().find(|c| c.id == *id) {
                None => {
                    return Err(CalibError::WrongCameras(format!(
                        "camera {id} ({serial}) is not in the calibration: recalibrate"
                    )));
                }
                Some(c) if c.serial != *serial => {
                    return Err(CalibError::WrongCameras(format!(
                        "camera {id} is {serial}, the calibration was made with {}: recalibrate",
                        c.serial
                    )));
                }
                Some(_) => {}
            }
        }
        Ok(())
    }
}

impl CameraEntry {
    pub fn world_from_camera(&self) -> DAffine3 {
        let r = DMat3::from_cols_array_2d(&self.rotation).transpose();
        DAffine3::from_mat3_translation(r, DVec3::from(self.translation_mm))
    }

    /// The core's camera model (validated).
    pub fn model(&self) -> Result<CameraModel, String> {
        let size = FrameSize::new(self.width, self.height).map_err(|e| e.to_string())?;
        let k = Intrinsics {
            size,
            fx: self.fx,
            fy: self.fy,
            ppx: self.ppx,
            ppy: self.ppy,
        };
        let w = self.world_from_camera();
        let m = w.matrix3.as_mat3();
        let a = Affine3A::from_mat3_translation(
            Mat3::from_cols(m.x_axis, m.y_axis, m.z_axis),
            w.translation.as_vec3(),
        );
        CameraModel::new(self.id, k, a).map_err(|e| e.to_string())
    }
}
