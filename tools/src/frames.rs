//! Recorded simulated frame sets: the same raw camera frames for the Rust stages and the
//! Python reference pipeline (`tools/python/reference_pipeline.py`), with what the firmware
//! made of each set, so the reference is checked against the firmware before it is timed.
//!
//! `democap-record-frames --out DIR --sets N` writes:
//! - `ir.npy` (uint8 [N, C, H, W]) and `depth.npy` (uint16 [N, C, H, W], raw depth units);
//! - `rig.json`: each camera's id, size, intrinsics, depth units and `world_from_camera`
//!   (3x4, row major, mm), the capture volume and the detector, fusion and T_N settings;
//! - the firmware's results per set: `cloud.npy` (float32 [N, 256, 3], NaN past the end),
//!   `cloud_len.npy` (int32 [N]), `observations.npy` (int32 [N]: observations fused),
//!   `normalization.npy` (float32 [N, 2, 3]: scale, offset) and `views.npy`
//!   (float32 [N, 2, 160, 160]).

use std::sync::Arc;

use democap_core::detect::DetectorConfig;
use democap_core::frame::{CameraModel, DepthFrame, IrFrame};
use democap_core::fuse::MAX_CLOUD_POINTS;
use democap_core::normalize::{NormalizationConfig, Scaling};
use democap_core::pipeline::{CameraInput, CloudPipeline, PipelineConfig};
use democap_core::ports::Trigger;
use democap_core::render::{VIEW_COUNT, VIEW_SIZE};
use democap_sim::{NoiseConfig, ProceduralWalk, RigConfig, SimRig};
use serde_json::json;

use crate::golden::GoldenFile;
use crate::npy;

/// One recorded frame set's raw frames, camera by camera.
#[derive(Debug, Clone)]
pub struct RecordedSet {
    pub ir: Vec<Vec<u8>>,
    pub depth: Vec<Vec<u16>>,
}

/// The recorded frames and the rig that took them.
#[derive(Debug)]
pub struct Recording {
    pub cameras: Vec<CameraModel>,
    pub depth_units_mm: f32,
    pub sets: Vec<RecordedSet>,
    pub config: PipelineConfig,
    pub volume: democap_core::frame::CaptureVolume,
}

/// Runs the default simulated rig (default noise, the procedural walk) for `sets` frame
/// sets, one every `stride` triggers after `skip` warm-up triggers.
pub fn record(sets: usize, skip: usize, stride: usize) -> Result<Recording, String> {
    let mut cfg = RigConfig::default_rig().map_err(|e| format!("default rig: {e}"))?;
    cfg.noise = NoiseConfig::default();
    let mut rig = SimRig::new(cfg, Arc::new(ProceduralWalk::new(3))).map_err(|e| e.to_string())?;
    let cameras = rig.camera_models();
    let depth_units_mm = 1.0;
    for _ in 0..skip {
        rig.trigger.fire().map_err(|e| format!("trigger: {e}"))?;
    }
    let mut out = Vec::with_capacity(sets);
    for _ in 0..sets {
        for _ in 0..stride.max(1) {
            rig.trigger.fire().map_err(|e| format!("trigger: {e}"))?;
        }
        let mut set = RecordedSet {
            ir: Vec::new(),
            depth: Vec::new(),
        };
        for cam in rig.cameras.iter_mut() {
            cam.render_latest()
                .map_err(|e| format!("camera render: {e}"))?;
            let f = cam.frame().map_err(|e| format!("camera frame: {e}"))?;
            set.ir.push(f.ir.pixels().to_vec());
            set.depth.push(f.depth.pixels().to_vec());
        }
        out.push(set);
    }
    Ok(Recording {
        cameras,
        depth_units_mm,
        sets: out,
        config: PipelineConfig::default(),
        volume: rig.volume,
    })
}

impl Recording {
    /// The frames of set `i` as core inputs.
    pub fn inputs(&self, i: usize) -> Result<Vec<CameraInput<'_>>, String> {
        let set = self.sets.get(i).ok_or(format!("no frame set {i}"))?;
        self.cameras
            .iter()
            .zip(set.ir.iter().zip(set.depth.iter()))
            .map(|(camera, (ir, depth))| {
                let size = camera.intrinsics().size;
                Ok(CameraInput {
                    camera,
                    ir: IrFrame::new(size, ir).map_err(|e| e.to_string())?,
                    depth: DepthFrame::new(size, self.depth_units_mm, depth)
                        .map_err(|e| e.to_string())?,
                })
            })
            .collect()
    }

    /// Reads a recording written by [`Recording::files`] (frames and rig only).
    pub fn read(dir: &std::path::Path) -> Result<Self, String> {
        let read = |name: &str| {
            let p = dir.join(name);
            std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))
        };
        let rig: serde_json::Value = serde_json::from_slice(&read("rig.json")?)
            .map_err(|e| format!("{}/rig.json: {e}", dir.display()))?;
        let (ir_shape, ir) = npy::decode::<u8>(&read("ir.npy")?)?;
        let (depth_shape, depth) = npy::decode::<u16>(&read("depth.npy")?)?;
        if ir_shape.len() != 4 || ir_shape != depth_shape {
            return Err(format!(
                "{}: ir {ir_shape:?} and depth {depth_shape:?} must be the same [sets, cameras, height, width]",
                dir.display()
            ));
        }
        let cams = rig["cameras"]
            .as_array()
            .ok_or("rig.json: no cameras array")?;
        let mut cameras = Vec::new();
        for c in cams {
            cameras.push(camera_from_json(c)?);
        }
        if cameras.len() != ir_shape[1] {
            return Err(format!(
                "rig.json has {} cameras, the frames {}",
                cameras.len(),
                ir_shape[1]
            ));
        }
        let depth_units_mm = rig["depth_units_mm"]
            .as_f64()
            .ok_or("rig.json: no depth_units_mm")? as f32;
        let v = |k: &str| -> Result<glam::Vec3, String> {
            let a = rig["volume"][k]
                .as_array()
                .filter(|a| a.len() == 3)
                .ok_or(format!("rig.json: volume.{k} must be 3 numbers"))?;
            let f = |i: usize| a[i].as_f64().unwrap_or(f64::NAN) as f32;
            Ok(glam::Vec3::new(f(0), f(1), f(2)))
        };
        let volume = democap_core::frame::CaptureVolume::new(v("min_mm")?, v("max_mm")?)
            .map_err(|e| format!("rig.json volume: {e}"))?;
        let pixels = ir_shape[2] * ir_shape[3];
        let per_set = ir_shape[1] * pixels;
        let sets = (0..ir_shape[0])
            .map(|s| RecordedSet {
                ir: (0..ir_shape[1])
                    .map(|c| ir[s * per_set + c * pixels..][..pixels].to_vec())
                    .collect(),
                depth: (0..ir_shape[1])
                    .map(|c| depth[s * per_set + c * pixels..][..pixels].to_vec())
                    .collect(),
            })
            .collect();
        Ok(Self {
            cameras,
            depth_units_mm,
            sets,
            config: PipelineConfig::default(),
            volume,
        })
    }

    /// The files of the recording, with the firmware's results for every set.
    pub fn files(&self) -> Result<Vec<GoldenFile>, String> {
        let n = self.sets.len();
        let c = self.cameras.len();
        let size = self.cameras.first().ok_or("no cameras")?.intrinsics().size;
        let (h, w) = (size.height() as usize, size.width() as usize);
        let ir: Vec<u8> = self.sets.iter().flat_map(|s| s.ir.concat()).collect();
        let depth: Vec<u16> = self.sets.iter().flat_map(|s| s.depth.concat()).collect();

        let mut pipeline = CloudPipeline::new(self.config, self.volume);
        let mut cloud = vec![f32::NAN; n * MAX_CLOUD_POINTS * 3];
        let mut cloud_len = vec![0i32; n];
        let mut observations = vec![0i32; n];
        let mut normalization = vec![f32::NAN; n * 6];
        let view_len = VIEW_COUNT * VIEW_SIZE * VIEW_SIZE;
        let mut views = vec![0f32; n * view_len];
        for i in 0..n {
            let inputs = self.inputs(i)?;
            let stats = pipeline.process(&inputs);
            for (k, p) in pipeline.cloud().points().iter().enumerate() {
                cloud[(i * MAX_CLOUD_POINTS + k) * 3..][..3]
                    .copy_from_slice(&p.position_world_mm.to_array());
            }
            cloud_len[i] = pipeline.cloud().len() as i32;
            observations[i] = pipeline.observations().len() as i32;
            if let Some(t) = pipeline.normalization() {
                normalization[i * 6..][..3].copy_from_slice(&t.scale.to_array());
                normalization[i * 6 + 3..][..3].copy_from_slice(&t.offset.to_array());
            }
            views[i * view_len..][..view_len].copy_from_slice(pipeline.views().as_slice());
            if stats.empty {
                return Err(format!("frame set {i} saw no markers"));
            }
        }
        let cameras: Vec<_> = self.cameras.iter().map(camera_json).collect();
        let d = &self.config.detector;
        let rig = json!({
            "cameras": cameras,
            "depth_units_mm": self.depth_units_mm,
            "volume": {
                "min_mm": self.volume.min_mm().to_array(),
                "max_mm": self.volume.max_mm().to_array(),
            },
            "detector": detector_json(d),
            "fusion": { "merge_radius_mm": self.config.fusion.merge_radius_mm },
            "normalization": normalization_json(&self.config.normalization),
        });
        let file = |name: &str, bytes: Vec<u8>| GoldenFile {
            name: name.into(),
            bytes,
        };
        Ok(vec![
            file(
                "rig.json",
                (serde_json::to_string_pretty(&rig).map_err(|e| e.to_string())? + "\n")
                    .into_bytes(),
            ),
            file("ir.npy", npy::encode(&[n, c, h, w], &ir)?),
            file("depth.npy", npy::encode(&[n, c, h, w], &depth)?),
            file("cloud.npy", npy::encode(&[n, MAX_CLOUD_POINTS, 3], &cloud)?),
            file("cloud_len.npy", npy::encode(&[n], &cloud_len)?),
            file("observations.npy", npy::encode(&[n], &observations)?),
            file(
                "normalization.npy",
                npy::encode(&[n, 2, 3], &normalization)?,
            ),
            file(
                "views.npy",
                npy::encode(&[n, VIEW_COUNT, VIEW_SIZE, VIEW_SIZE], &views)?,
            ),
        ])
    }
}

fn camera_json(m: &CameraModel) -> serde_json::Value {
    let k = m.intrinsics();
    let a = m.world_from_camera();
    let r = glam::Mat3::from(a.matrix3);
    let t = a.translation;
    // Row major 3x4: [R | t], R's rows.
    let rows: Vec<[f32; 4]> = (0..3)
        .map(|i| {
            let row = r.row(i);
            [row.x, row.y, row.z, t[i]]
        })
        .collect();
    json!({
        "id": m.id(),
        "width": k.size.width(),
        "height": k.size.height(),
        "fx": k.fx, "fy": k.fy, "ppx": k.ppx, "ppy": k.ppy,
        "world_from_camera": rows,
    })
}

fn camera_from_json(c: &serde_json::Value) -> Result<CameraModel, String> {
    let num = |k: &str| {
        c[k].as_f64()
            .ok_or(format!("rig.json camera: {k} must be a number"))
    };
    let size = democap_core::frame::FrameSize::new(num("width")? as u16, num("height")? as u16)
        .map_err(|e| format!("rig.json camera size: {e}"))?;
    let k = democap_core::frame::Intrinsics {
        size,
        fx: num("fx")? as f32,
        fy: num("fy")? as f32,
        ppx: num("ppx")? as f32,
        ppy: num("ppy")? as f32,
    };
    let rows = c["world_from_camera"]
        .as_array()
        .filter(|r| r.len() == 3)
        .ok_or("rig.json camera: world_from_camera must be 3 rows of 4")?;
    let mut m = [[0f32; 4]; 3];
    for (i, row) in rows.iter().enumerate() {
        let row = row
            .as_array()
            .filter(|r| r.len() == 4)
            .ok_or("rig.json camera: world_from_camera must be 3 rows of 4")?;
        for (j, v) in row.iter().enumerate() {
            m[i][j] = v
                .as_f64()
                .ok_or("rig.json camera: non-numeric world_from_camera")?
                as f32;
        }
    }
    let r = glam::Mat3::from_cols(
        glam::Vec3::new(m[0][0], m[1][0], m[2][0]),
        glam::Vec3::new(m[0][1], m[1][1], m[2][1]),
        glam::Vec3::new(m[0][2], m[1][2], m[2][2]),
    );
    let t = glam::Vec3::new(m[0][3], m[1][3], m[2][3]);
    let world_from_camera = glam::Affine3A::from_mat3_translation(r, t);
    CameraModel::new(num("id")? as u8, k, world_from_camera)
        .map_err(|e| format!("rig.json camera: {e}"))
}

fn detector_json(d: &DetectorConfig) -> serde_json::Value {
    json!({
        "ir_threshold": d.ir_threshold,
        "min_area_px": d.min_area_px,
        "max_area_px": d.max_area_px,
        "max_aspect_ratio": d.max_aspect_ratio,
        "min_fill_ratio": d.min_fill_ratio,
        "rim_px": d.rim_px,
        "min_valid_depth_px": d.min_valid_depth_px,
        "marker_radius_mm": d.marker_radius_mm,
        "near_window_mm": d.near_window_mm,
        "min_depth_mm": d.min_depth_mm,
        "max_depth_mm": d.max_depth_mm,
    })
}

fn normalization_json(n: &NormalizationConfig) -> serde_json::Value {
    json!({
        "scaling": match n.scaling { Scaling::PerAxis => "per_axis", Scaling::Uniform => "uniform" },
        "margin": n.margin,
        "min_extent_mm": n.min_extent_mm,
    })
}
