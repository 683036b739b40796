//! Training and evaluation datasets: real motion (Bandai-Namco splits, the SFU take)
//! through subject variety and the point-level capture simulator, written as `.npy` arrays
//! plus an `index.json` that Python reads without Rust (docs/dataset.md).
//!
//! A split is written into `<out>/<split>.partial/` and renamed to `<out>/<split>/` only
//! when complete, so an interrupted run never leaves a half-written split that looks whole.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use democap_core::body::{JOINT_COUNT, MARKER_COUNT};
use democap_core::detect::Observations;
use democap_core::fuse::{FusionConfig, RawCloud, fuse_observations};
use democap_sim::RigConfig;
use democap_sim::body::{BodyPose, MarkerState, markers};
use democap_sim::bvh::{Bvh, JointTrack, SkeletonMap};
use democap_sim::clip::{ClipMotion, wrap_shift};
use democap_sim::markers_file::MarkerTrajectories;
use democap_sim::placement::joint_orientations;
use democap_sim::points::PointSim;
use democap_sim::subject::estimate_stature_mm;
use glam::Vec3;
use serde_json::json;

use crate::npy;

/// Dataset sampling rate by default: the simulated rig's, and the rate every shipped number
/// was measured at.
pub const DATASET_FPS: f64 = 30.0;

/// The fastest sampling rate a split takes (the refinement's fastest rig rate), Hz.
pub const MAX_DATASET_FPS: f64 = 1000.0;

/// Clips' hips paths are wrapped into a square of this half-size around their centre (see
/// `ClipMotion::wrapped`), so travelling clips stay in the capture space.
pub use democap_sim::clip::WRAP_HALF_EXTENT_MM;

/// The splits of `shared/data/README.md`, plus the SFU real-placement set.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    Train,
    Val,
    Test,
    /// The SFU take with its real Vicon markers, resampled to 30 fps (or another rate that
    /// divides its 120).
    Sfu,
}

impl Split {
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "train" => Ok(Self::Train),
            "val" => Ok(Self::Val),
            "test" => Ok(Self::Test),
            "sfu" => Ok(Self::Sfu),
            other => Err(format!("unknown split '{other}': train, val, test or sfu")),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Val => "val",
            Self::Test => "test",
            Self::Sfu => "sfu",
        }
    }
}

/// Labels from a Bandai file name `dataset-N_<content>_<style>_<take>.bvh.gz`.
pub fn bandai_labels(file_name: &str) -> Result<(String, String, String), String> {
    let stem = file_name
        .strip_suffix(".bvh.gz")
        .or_else(|| file_name.strip_suffix(".bvh"))
        .ok_or_else(|| format!("{file_name}: not a .bvh(.gz) file"))?;
    let rest = stem
        .split_once('_')
        .filter(|(d, _)| d.starts_with("dataset-"))
        .map(|(_, r)| r)
        .ok_or_else(|| format!("{file_name}: name does not start with 'dataset-N_'"))?;
    let parts: Vec<&str> = rest.split('_').collect();
    match parts.as_slice() {
        [content, style, take] => Ok((content.to_string(), style.to_string(), take.to_string())),
        _ => Err(format!(
            "{file_name}: expected dataset-N_<content>_<style>_<take>.bvh.gz"
        )),
    }
}

/// The rig of a `--rig FILE` flag, or the built-in one (democap-dataset's default), with the
/// exit code a tool gives for each failure (66: unreadable, 78: not a valid rig, 70: the
/// built-in rig itself).
pub fn load_rig(path: Option<&Path>) -> Result<RigConfig, (u8, String)> {
    match path {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).map_err(|e| (66, format!("{}: {e}", p.display())))?;
            RigConfig::from_toml(&text).map_err(|e| (78, format!("{}: {e}", p.display())))
        }
        None => RigConfig::default_rig().map_err(|e| (70, e.to_string())),
    }
}

/// What to generate.
#[derive(Clone, Debug)]
pub struct DatasetOptions {
    pub data_dir: PathBuf,
    pub out_dir: PathBuf,
    pub split: Split,
    pub seed: u64,
    pub rig: RigConfig,
    /// Only the first N clips (for quick runs and tests).
    pub limit_clips: Option<usize>,
    /// Samples per second of each clip ([`DATASET_FPS`] by default): Bandai clips are
    /// sampled between their frames (interpolated), the SFU take at every Nth of its frames.
    pub fps: f64,
    /// Replace an existing split.
    pub force: bool,
    /// Print progress with an ETA to stderr.
    pub progress: bool,
}

/// What was written.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetSummary {
    pub dir: PathBuf,
    pub clips: usize,
    pub samples: usize,
    pub cloud_points: usize,
    pub seconds: f64,
}

#[derive(Default)]
struct Arrays {
    cloud_offsets: Vec<i64>,
    cloud_points: Vec<f32>,
    cloud_camera_mask: Vec<u8>,
    markers: Vec<f32>,
    marker_seen_by: Vec<u8>,
    joints: Vec<f32>,
    orientations: Vec<f32>,
    sample_clip: Vec<i32>,
    sample_frame: Vec<i32>,
}

struct Generator {
    sim: PointSim,
    observations: Observations,
    cloud: RawCloud,
    fusion: FusionConfig,
    arrays: Arrays,
}

impl Generator {
    /// One sample: `pose` drives the body (occlusion), `true_markers` are observed (NaN =
    /// missing in the source).
    fn sample(
        &mut self,
        pose: &BodyPose,
        joints: &[Vec3; JOINT_COUNT],
        true_markers: Option<&[Vec3; MARKER_COUNT]>,
        clip: i32,
        frame: i32,
    ) {
        self.observations.clear();
        let truth = match true_markers {
            None => self.sim.observe(pose, 0xff, &mut self.observations),
            Some(real) => {
                let mut states = [MarkerState::default(); MARKER_COUNT];
                markers(pose, &mut states);
                for (s, r) in states.iter_mut().zip(real.iter()) {
                    s.position_mm = *r;
                }
                self.sim
                    .observe_markers(pose, &states, 0xff, &mut self.observations)
            }
        };
        fuse_observations(self.observations.as_slice(), &self.fusion, &mut self.cloud);
        let a = &mut self.arrays;
        for p in self.cloud.points() {
            a.cloud_points.extend(p.position_world_mm.to_array());
            a.cloud_camera_mask.push(p.camera_mask);
        }
        a.cloud_offsets.push(a.cloud_camera_mask.len() as i64);
        let marker_positions: [Vec3; MARKER_COUNT] = match true_markers {
            Some(real) => *real,
            None => self.sim.markers().map(|m| m.position_mm),
        };
        for m in &marker_positions {
            a.markers.extend(m.to_array());
        }
        a.marker_seen_by.extend(truth.seen_by);
        for j in joints {
            a.joints.extend(j.to_array());
        }
        for q in joint_orientations(joints, &marker_positions) {
            a.orientations.extend(q.to_array());
        }
        a.sample_clip.push(clip);
        a.sample_frame.push(frame);
    }
}

fn progress_line(done: usize, total: usize, samples: usize, started: Instant) -> String {
    let elapsed = started.elapsed().as_secs_f64();
    let eta = if done == 0 {
        f64::NAN
    } else {
        elapsed / done as f64 * (total - done) as f64
    };
    let width = 30;
    let filled = width * done / total.max(1);
    format!(
        "\r[{}{}] {done}/{total} clips, {samples} samples, {elapsed:.0}s elapsed, ETA {eta:.0}s ",
        "#".repeat(filled),
        " ".repeat(width - filled)
    )
}

/// Generates one split. Errors name the file or the problem; nothing half-written stays
/// under the split's final name.
pub fn generate(opts: &DatasetOptions) -> Result<DatasetSummary, String> {
    let started = Instant::now();
    let final_dir = opts.out_dir.join(opts.split.name());
    if final_dir.exists() && !opts.force {
        return Err(format!(
            "{} exists; pass --force to replace it",
            final_dir.display()
        ));
    }
    if !(opts.fps.is_finite() && opts.fps > 0.0 && opts.fps <= MAX_DATASET_FPS) {
        return Err(format!(
            "--fps {}: the samples' rate must be above 0 and at most {MAX_DATASET_FPS} Hz",
            opts.fps
        ));
    }
    let partial = opts.out_dir.join(format!("{}.partial", opts.split.name()));
    let mut generator = Generator {
        sim: PointSim::new(&opts.rig, opts.seed ^ 0xda7a).map_err(|e| e.to_string())?,
        observations: Observations::new(),
        cloud: RawCloud::new(),
        fusion: FusionConfig::default(),
        arrays: Arrays {
            cloud_offsets: vec![0],
            ..Arrays::default()
        },
    };
    let mut clips_index = Vec::new();
    match opts.split {
        Split::Sfu => {
            let bvh_path = opts.data_dir.join("sfu/0005_Jogging001.bvh.gz");
            let bvh = Bvh::read(&bvh_path).map_err(|e| e.to_string())?;
            let map = SkeletonMap::sfu(&bvh, &bvh_path.display().to_string())
                .map_err(|e| e.to_string())?;
            let track = JointTrack::from_bvh(&bvh, &map);
            let markers_path = opts.data_dir.join("sfu/0005_Jogging001.txt.gz");
            let traj = MarkerTrajectories::read(&markers_path).map_err(|e| e.to_string())?;
            let columns: Vec<Option<usize>> = democap_core::body::MARKER_LABELS
                .iter()
                .map(|l| {
                    let sub = crate::placement_fit::SUBSTITUTES
                        .iter()
                        .find(|s| s.0 == *l)
                        .map(|s| s.1);
                    traj.label_index(l)
                        .or_else(|| sub.and_then(|s| traj.label_index(s)))
                })
                .collect();
            if let Some(i) = columns.iter().position(|c| c.is_none()) {
                return Err(format!(
                    "{}: no column for DeMoCap marker {}",
                    markers_path.display(),
                    democap_core::body::MARKER_LABELS[i]
                ));
            }
            // The take walks across the room: centre it in the volume.
            let mean = track.mean_hips_mm();
            let shift = Vec3::new(-mean.x, 0.0, -mean.z);
            // Every `step`th frame of the take: a rate that divides the take's.
            let source_fps = 1.0 / track.frame_time_secs;
            let step = (source_fps / opts.fps).round().max(1.0);
            if ((source_fps / step) - opts.fps).abs() > 1e-3 * opts.fps {
                return Err(format!(
                    "--fps {}: the SFU take is {source_fps:.0} Hz; it is sampled at every Nth of \
                     its frames, so the rate must divide {source_fps:.0} ({:.0}, {:.0}, {:.0}, ...)",
                    opts.fps,
                    source_fps,
                    source_fps / 2.0,
                    source_fps / 4.0
                ));
            }
            let step = step as usize;
            let mut frames = 0;
            for (f, j) in track.joints_mm.iter().enumerate().step_by(step) {
                // Centred, and the path wrapped into the capture space as for Bandai clips.
                let hips = j[democap_core::body::joint::HIPS] + shift;
                let frame_shift = shift + wrap_shift(hips, WRAP_HALF_EXTENT_MM);
                let joints = j.map(|p| p + frame_shift);
                let mut real = [Vec3::NAN; MARKER_COUNT];
                for (r, c) in real.iter_mut().zip(columns.iter()) {
                    if let Some(p) = c.and_then(|c| traj.frames[f][c]) {
                        *r = p + frame_shift;
                    }
                }
                let pose = BodyPose::from_joints(&joints);
                generator.sample(&pose, &joints, Some(&real), 0, f as i32);
                frames += 1;
            }
            clips_index.push(json!({
                "file": "sfu/0005_Jogging001",
                "content": "jogging",
                "style": "sfu-0005",
                "take": "001",
                "first_sample": 0,
                "samples": frames,
                "stature_mm": estimate_stature_mm(&track.joints_mm),
                "source_fps": (1.0 / track.frame_time_secs).round(),
            }));
        }
        split => {
            let dir = opts.data_dir.join("bandai").join(split.name());
            let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
                .map_err(|e| format!("{}: {e}", dir.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.to_string_lossy().ends_with(".bvh.gz"))
                .collect();
            files.sort();
            if files.is_empty() {
                return Err(format!("{}: no .bvh.gz files: empty split", dir.display()));
            }
            if let Some(n) = opts.limit_clips {
                files.truncate(n);
            }
            let total = files.len();
            for (ci, path) in files.iter().enumerate() {
                let file_name = path
                    .file_name()
                    .map(|f| f.to_string_lossy().to_string())
                    .unwrap_or_default();
                let (content, style, take) = bandai_labels(&file_name)?;
                let bvh = Bvh::read(path).map_err(|e| e.to_string())?;
                let map = SkeletonMap::bandai(&bvh, &path.display().to_string())
                    .map_err(|e| e.to_string())?;
                let track = JointTrack::from_bvh(&bvh, &map);
                if track.is_empty() {
                    return Err(format!("{}: no frames", path.display()));
                }
                // Worn and placed as `democap run --motion FILE --motion-index ci` plays it.
                let clip = ClipMotion::as_in_split(track, opts.seed, ci as u64);
                let subject = *clip.subject();
                let yaw = clip.yaw_rad();
                let first = generator.arrays.sample_clip.len();
                let frames = (clip.duration_secs() * opts.fps).floor() as usize + 1;
                for f in 0..frames {
                    let t = f as f64 / opts.fps;
                    let mut joints = [Vec3::ZERO; JOINT_COUNT];
                    clip.joints_at(t, &mut joints);
                    let mut pose = BodyPose::from_joints(&joints);
                    pose.marker_jitter_mm = subject.marker_jitter_mm;
                    generator.sample(&pose, &joints, None, ci as i32, f as i32);
                }
                clips_index.push(json!({
                    "file": file_name,
                    "content": content,
                    "style": style,
                    "take": take,
                    "first_sample": first,
                    "samples": frames,
                    "stature_mm": subject.stature_mm,
                    "yaw_rad": yaw,
                }));
                // Every 2% of the clips, not every clip.
                if opts.progress && ((ci + 1) % (total / 50).max(1) == 0 || ci + 1 == total) {
                    eprint!(
                        "{}",
                        progress_line(ci + 1, total, generator.arrays.sample_clip.len(), started)
                    );
                }
            }
            if opts.progress {
                eprintln!();
            }
        }
    }
    let a = generator.arrays;
    let n = a.sample_clip.len();
    if n == 0 {
        return Err("no samples generated".into());
    }
    let total_points = a.cloud_camera_mask.len();
    if partial.exists() {
        std::fs::remove_dir_all(&partial).map_err(|e| format!("{}: {e}", partial.display()))?;
    }
    std::fs::create_dir_all(&partial).map_err(|e| format!("{}: {e}", partial.display()))?;
    let write = |name: &str, bytes: Result<Vec<u8>, String>| -> Result<(), String> {
        let bytes = bytes.map_err(|e| format!("{name}: {e}"))?;
        let path = partial.join(name);
        let mut f = std::fs::File::create(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        f.write_all(&bytes)
            .and_then(|_| f.sync_all())
            .map_err(|e| format!("{}: {e}", path.display()))
    };
    write("cloud_offsets.npy", npy::encode(&[n + 1], &a.cloud_offsets))?;
    write(
        "cloud_points_mm.npy",
        npy::encode(&[total_points, 3], &a.cloud_points),
    )?;
    write(
        "cloud_camera_mask.npy",
        npy::encode(&[total_points], &a.cloud_camera_mask),
    )?;
    write(
        "markers_mm.npy",
        npy::encode(&[n, MARKER_COUNT, 3], &a.markers),
    )?;
    write(
        "marker_seen_by.npy",
        npy::encode(&[n, MARKER_COUNT], &a.marker_seen_by),
    )?;
    write(
        "joints_mm.npy",
        npy::encode(&[n, JOINT_COUNT, 3], &a.joints),
    )?;
    write(
        "joint_orientations_xyzw.npy",
        npy::encode(&[n, JOINT_COUNT, 4], &a.orientations),
    )?;
    write("sample_clip.npy", npy::encode(&[n], &a.sample_clip))?;
    write("sample_frame.npy", npy::encode(&[n], &a.sample_frame))?;
    let index = json!({
        "format": 1,
        "split": opts.split.name(),
        "seed": opts.seed,
        "fps": opts.fps,
        "samples": n,
        "cloud_points": total_points,
        "generator": "cargo run --release -p democap-tools --bin democap-dataset",
        "world": "right-handed, millimetres, Y up, origin on the floor at the volume centre",
        "rig_cameras": opts.rig.cameras.len(),
        "marker_labels": democap_core::body::MARKER_LABELS.to_vec(),
        "joint_names": democap_core::body::JOINT_NAMES.to_vec(),
        "arrays": {
            "cloud_offsets": "int64 [samples + 1]: sample i's raw cloud is rows offsets[i]..offsets[i+1] of the cloud arrays",
            "cloud_points_mm": "float32 [points, 3]: raw cloud points (fused observations)",
            "cloud_camera_mask": "uint8 [points]: bit c set when camera c saw the point",
            "markers_mm": "float32 [samples, 53, 3]: true markers; NaN where the source had none",
            "marker_seen_by": "uint8 [samples, 53]: bit c set when camera c observed the marker",
            "joints_mm": "float32 [samples, 19, 3]: true joints",
            "joint_orientations_xyzw": "float32 [samples, 19, 4]: joint orientations (x along the bone, z towards the segment's markers), unit quaternions",
            "sample_clip": "int32 [samples]: index into clips",
            "sample_frame": "int32 [samples]: frame of the source clip",
        },
        "clips": clips_index,
    });
    let text = serde_json::to_string_pretty(&index).map_err(|e| e.to_string())?;
    write("index.json", Ok((text + "\n").into_bytes()))?;
    if final_dir.exists() {
        std::fs::remove_dir_all(&final_dir).map_err(|e| format!("{}: {e}", final_dir.display()))?;
    }
    std::fs::rename(&partial, &final_dir).map_err(|e| format!("{}: {e}", final_dir.display()))?;
    Ok(DatasetSummary {
        dir: final_dir,
        clips: clips_index_len(&index),
        samples: n,
        cloud_points: total_points,
        seconds: started.elapsed().as_secs_f64(),
    })
}

fn clips_index_len(index: &serde_json::Value) -> usize {
    index["clips"].as_array().map_or(0, |a| a.len())
}

/// The default output folder (outside the repository's tracked files).
pub fn default_out_dir() -> &'static Path {
    Path::new("target/datasets")
}
