//! `democap run`: trigger -> cameras -> detection -> fusion -> T_N -> views on the capture
//! thread, then the model -> labelled markers and joints -> encode -> UDP on the solve thread
//! (see [`crate::hot`]), a status line every interval, the control endpoint and discovery on
//! their own threads.
//!
//! With `--model off` the markers and joints in the simulated rig's frames are the
//! simulator's truth, flagged `FLAG_SIMULATED_TRUTH`, so clients, recorders and exporters can
//! be tested without the network.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use democap_board::MonotonicClock;
use democap_calib::bump::BumpMonitor;
use democap_calib::file::CalibrationFile;
use democap_core::body::{JOINT_COUNT, MARKER_COUNT, SCORED_JOINTS};
use democap_core::frame::{CameraModel, DepthFrame, IrFrame};
use democap_core::osc::{self, MAX_OSC_BYTES};
use democap_core::pipeline::{
    CameraInput, CameraOutcome, CloudPipeline, FrameSetStats, PipelineConfig,
};
use democap_core::ports::{CameraSource, Clock, ErrorKind, Trigger};
use democap_core::refine::Refiner;
use democap_core::sync::{Assignment, FrameGrouper};
use democap_core::wire::{
    CameraHealth, FLAG_INCOMPLETE, FLAG_SIMULATED, FLAG_SIMULATED_TRUTH, JointSample, MarkerSample,
    PoseFrame,
};
use democap_sim::CameraTruth;
use democap_sim::body::BodyPose;
use democap_sim::bvh::JointTrack;
use democap_sim::clip::ClipMotion;
use democap_sim::eval::match_cloud;
use democap_sim::placement::joint_orientations;
use democap_sim::{MotionSource, NoiseConfig, ProceduralWalk, RigConfig, SimRig};
use glam::Vec3;

use crate::capture::{CameraThreads, Collected, Fault};
use crate::config::ModelChoice;
use crate::control::{CameraStatus, Shared, Status, SubjectStatus, start_discovery, start_http};
use crate::field::{HealthMonitor, LedChoice, spawn_led};
use crate::hot::{Handoff, Job, Role, Solver, set_role, with_role};
use crate::output::{OutputSwap, PoseSender, Recorder, encode_frame};
use crate::{AppError, RunArgs};
use democap_board::profile::BoardProfile;
use democap_board::systemd::Notifier;
use democap_core::health::{Coverage, IntervalCounts};
use democap_core::wire::{FLAG_NOT_SOLVED, FLAG_UNCALIBRATED};
use democap_model::PoseModel;
use std::sync::Mutex;

/// Gate for counting a true marker as recovered in the status line, mm.
const RECOVERY_GATE_MM: f32 = 100.0;
/// Latencies kept for the percentiles.
const LATENCY_WINDOW: usize = 1024;

fn load_rig(args: &RunArgs) -> Result<RigConfig, AppError> {
    let mut cfg = match &args.rig {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| AppError::Input(format!("{}: {e}", path.display())))?;
            RigConfig::from_toml(&text)
                .map_err(|e| AppError::Config(format!("{}: {e}", path.display())))?
        }
        None => RigConfig::default_rig()
            .map_err(|e| AppError::Internal(format!("built-in rig: {e}")))?,
    };
    if let Some(seed) = args.seed {
        cfg.seed = seed;
    }
    if args.no_noise {
        cfg.noise = NoiseConfig::off();
    }
    Ok(cfg)
}

/// `off` or an address.
fn parse_addr(flag: &str, value: &str) -> Result<Option<SocketAddr>, AppError> {
    if value == "off" {
        return Ok(None);
    }
    value
        .parse()
        .map(Some)
        .map_err(|e| AppError::Config(format!("{flag} {value}: not an IP:port or 'off' ({e})")))
}

/// Accumulates one status interval.
#[derive(Default)]
struct Interval {
    frames: u64,
    observations: u64,
    cloud_points: u64,
    observable: u64,
    recovered: u64,
    camera_failures: u64,
    empty: u64,
    sim_nanos: u64,
    pipeline_nanos: u64,
    pipeline_max_nanos: u64,
    errors_mm: Vec<f32>,
    per_camera_observations: [u64; 8],
    /// Frame sets each camera delivered a usable frame to.
    per_camera_delivered: [u64; 8],
}

impl Interval {
    fn line(
        &mut self,
        elapsed_secs: f64,
        interval_secs: f64,
        cameras: usize,
        latency: (f64, f64),
    ) -> String {
        let f = self.frames.max(1) as f64;
        self.errors_mm.sort_unstable_by(f32::total_cmp);
        let p50 = self
            .errors_mm
            .get(self.errors_mm.len() / 2)
            .copied()
            .unwrap_or(f32::NAN);
        let recall = if self.observable == 0 {
            f64::NAN
        } else {
            self.recovered as f64 / self.observable as f64
        };
        format!(
            "t={elapsed_secs:.1}s fps={:.1} obs/cam={:.1} cloud={:.1} recall={recall:.3} \
             err_p50={p50:.1}mm sim={:.2}ms pipeline={:.2}ms (max {:.2}) latency p50={:.2}ms \
             p99={:.2}ms failed_cams={} empty={}",
            self.frames as f64 / interval_secs,
            self.observations as f64 / f / cameras.max(1) as f64,
            self.cloud_points as f64 / f,
            self.sim_nanos as f64 / f / 1e6,
            self.pipeline_nanos as f64 / f / 1e6,
            self.pipeline_max_nanos as f64 / 1e6,
            latency.0,
            latency.1,
            self.camera_failures,
            self.empty,
        )
    }
}

fn camera_state(c: &CameraOutcome) -> (u8, &'static str, u8) {
    match c {
        CameraOutcome::Detected(s) => (0, "ok", s.observations.min(255) as u8),
        CameraOutcome::Absent => (2, "missing", 0),
        CameraOutcome::Failed(_) => (3, "failed", 0),
        CameraOutcome::Unavailable(ErrorKind::Timeout) => (1, "late", 0),
        CameraOutcome::Unavailable(ErrorKind::Disconnected) => (4, "lost", 0),
        CameraOutcome::Unavailable(_) => (3, "failed", 0),
    }
}

/// The frame of a simulated frame set: the simulator's truth as markers and joints.
/// The frame's camera health and, without a model, the simulator's truth. `truths` holds
/// the truth of each camera slot that delivered to this set.
fn truth_frame(
    rig: &SimRig,
    models: &[CameraModel],
    truths: &[Option<&CameraTruth>],
    stats: &FrameSetStats,
    sequence: u32,
    frame: &mut PoseFrame,
) {
    *frame = PoseFrame::new(sequence);
    let first = truths.iter().flatten().next().copied();
    for (slot, m) in models.iter().enumerate().take(8) {
        let (status, _, observations) = camera_state(&stats.cameras[slot]);
        let offset = match (truths.get(slot).copied().flatten(), first) {
            (Some(t), Some(f)) => {
                t.mid_exposure_nanos as i64 - rig.trigger.pulse_time_nanos(f.pulse_index) as i64
            }
            _ => 0,
        };
        let _ = frame.cameras.push(CameraHealth {
            camera_id: m.id(),
            status,
            observations,
            exposure_offset_nanos: offset.clamp(i32::MIN as i64, i32::MAX as i64) as i32,
        });
    }
    let Some(truth) = first else {
        return;
    };
    let markers = truth.markers_world_mm;
    for (i, m) in markers.iter().enumerate() {
        let mut mask = 0u8;
        for (slot, t) in truths.iter().enumerate() {
            if let Some(t) = t
                && t.drawn[i]
            {
                mask |= 1 << models[slot].id();
            }
        }
        let _ = frame.markers.push(MarkerSample {
            label: i as u8,
            position_mm: m.to_array(),
            confidence: 255,
            camera_mask: mask,
        });
    }
    let mut pose = BodyPose::default();
    rig.motion().sample(truth.mid_exposure_nanos, &mut pose);
    let mut joints = [Vec3::ZERO; JOINT_COUNT];
    joints.copy_from_slice(pose.joints());
    let q = joint_orientations(&joints, &markers);
    for (i, (p, q)) in joints.iter().zip(q.iter()).enumerate() {
        let s = |v: f32| (v.clamp(-1.0, 1.0) * 32767.0).round() as i16;
        let _ = frame.joints.push(JointSample {
            joint: i as u8,
            position_mm: p.to_array(),
            orientation_xyzw_i16: [s(q.x), s(q.y), s(q.z), s(q.w)],
            confidence: 255,
        });
    }
}

/// A camera of the rig contributed nothing usable to the set.
fn flags_incomplete(stats: &FrameSetStats, cameras: usize) -> bool {
    stats
        .cameras
        .iter()
        .take(cameras)
        .any(|c| !matches!(c, CameraOutcome::Detected(_)))
}

fn percentile_ms(window: &[u64], p: f64) -> f64 {
    if window.is_empty() {
        return f64::NAN;
    }
    let mut v = window.to_vec();
    v.sort_unstable();
    v[((v.len() - 1) as f64 * p).round() as usize] as f64 / 1e6
}

/// Latency samples and output counters, written by whichever thread emits frames.
#[derive(Clone, Copy)]
struct EmitStats {
    /// Trigger -> sent, ns (last LATENCY_WINDOW frames).
    latencies: [u64; LATENCY_WINDOW],
    /// Last camera frame received -> sent (the processing latency), ns, same frames.
    processing: [u64; LATENCY_WINDOW],
    len: usize,
    next: usize,
    max_nanos: u64,
    processing_max_nanos: u64,
    emitted: u64,
    solved: u64,
    not_solved: u64,
    model_failures: u64,
    model_nanos: u64,
    marker_error_mm_sum: f64,
    joint_error_mm_sum: f64,
    error_frames: u64,
    /// The scored joints within 50 mm of the truth, summed over the same sets.
    joints_within_50mm: u64,
    /// Markers the refinement placed on measured points (two cameras' rays, or a camera's
    /// own point near it), summed over the solved sets.
    measured_markers: u64,
    /// Of those, the ones on a camera's own point near it.
    single_camera_markers: u64,
    /// Solved sets the refinement refined with a camera of the rig lost.
    camera_lost_sets: u64,
    /// Body segments the refinement fitted to measured markers, summed over the solved sets.
    fitted_segments: u64,
    /// Segment fits that taught the subject calibration, summed over the solved sets.
    subject_taught: u64,
    /// The solved sets the refinement judged, and their mean joint confidences summed.
    judged_sets: u64,
    joint_confidence_sum: f64,
    /// Allocations inside one model call: fewest and most seen (with the counting allocator).
    model_allocations_min: u64,
    model_allocations_max: u64,
    pool_allocations_min: u64,
    pool_allocations_max: u64,
    pool_carved_at_warm_up: usize,
    send_errors: u64,
    recorder_drops: u64,
    recording: bool,
    recorded_frames: u64,
}

impl Default for EmitStats {
    fn default() -> Self {
        Self {
            latencies: [0; LATENCY_WINDOW],
            processing: [0; LATENCY_WINDOW],
            len: 0,
            next: 0,
            max_nanos: 0,
            processing_max_nanos: 0,
            emitted: 0,
            solved: 0,
            not_solved: 0,
            model_failures: 0,
            model_nanos: 0,
            marker_error_mm_sum: 0.0,
            joint_error_mm_sum: 0.0,
            error_frames: 0,
            joints_within_50mm: 0,
            measured_markers: 0,
            single_camera_markers: 0,
            camera_lost_sets: 0,
            fitted_segments: 0,
            subject_taught: 0,
            judged_sets: 0,
            joint_confidence_sum: 0.0,
            model_allocations_min: u64::MAX,
            model_allocations_max: 0,
            pool_allocations_min: u64::MAX,
            pool_allocations_max: 0,
            pool_carved_at_warm_up: 0,
            send_errors: 0,
            recorder_drops: 0,
            recording: false,
            recorded_frames: 0,
        }
    }
}

impl EmitStats {
    fn latency(&mut self, nanos: u64, processing_nanos: u64) {
        self.latencies[self.next] = nanos;
        self.processing[self.next] = processing_nanos;
        self.next = (self.next + 1) % LATENCY_WINDOW;
        self.len = (self.len + 1).min(LATENCY_WINDOW);
        self.max_nanos = self.max_nanos.max(nanos);
        self.processing_max_nanos = self.processing_max_nanos.max(processing_nanos);
    }

    /// A sum over the solved frame sets, per solved set (0 before the first).
    fn per_solved(&self, sum: u64) -> f64 {
        sum as f64 / self.solved.max(1) as f64
    }
}

/// What a finished run did (for tests and the exit message).
#[derive(Debug, Clone, Default)]
pub struct RunReport {
    pub frame_sets: u64,
    pub emitted: u64,
    pub solved: u64,
    pub not_solved: u64,
    pub model_failures: u64,
    pub dropped_oldest: u64,
    pub mean_model_ms: f64,
    /// Mean error of the solved markers / the 17 scored joints against the simulator's
    /// truth, mm (democap-eval's MPMPE and MPJPE over the solved sets).
    pub marker_error_mm: f64,
    pub joint_error_mm: f64,
    /// The share of those joints within 50 mm (PCK3D@50), 0..1.
    pub joint_pck50: f64,
    /// The solved sets those are over.
    pub truth_sets: u64,
    /// Mean number of markers per solved set that the refinement placed on measured points:
    /// where two cameras' rays meet, or on a camera's own point near it (0 with
    /// `--no-refine`).
    pub measured_markers_per_set: f64,
    /// Of those, the ones on a camera's own point near it.
    pub single_camera_markers_per_set: f64,
    /// Solved sets refined with a camera of the rig lost (silent for `[refine]
    /// camera_lost_sets` sets: the near single-camera points then reach further).
    pub sets_with_a_camera_lost: u64,
    /// Mean number of body segments per solved set the refinement fitted to measured
    /// markers (0 with `--no-refine`).
    pub segments_per_set: f64,
    /// The mean joint confidence of the refined sets (the mean chance a joint is within
    /// 50 mm, `democap_core::refine::Refiner::joint_confidence`); NaN with `--no-refine`.
    pub mean_joint_confidence: f64,
    /// System allocations per model call after warm-up (min, max): zero with the pool.
    pub model_allocations_per_call: (u64, u64),
    /// Allocations per model call served by the model pool after warm-up (min, max).
    pub model_pool_allocations_per_call: (u64, u64),
    /// Bytes of the model pool carved into blocks by the end of the run (its high water).
    pub model_pool_carved_bytes: usize,
    /// The same when the solve thread's warm-up ended (equal to the above: no growth).
    pub model_pool_carved_bytes_at_warm_up: usize,
    pub latency_ms_p50: f64,
    pub latency_ms_p99: f64,
    pub latency_ms_max: f64,
    /// Frame sets sent flagged incomplete (a camera missing, late or failed).
    pub incomplete_sets: u64,
    /// Per camera: frame sets it had no frame for by the deadline.
    pub camera_missing: Vec<u64>,
    /// Per camera: frames that arrived after their set's deadline (dropped).
    pub camera_late: Vec<u64>,
    /// Last camera frame received -> packet sent, ms (the last 1,024 frames; max: all).
    pub processing_ms_p50: f64,
    pub processing_ms_p99: f64,
    pub processing_ms_max: f64,
    /// The state and camera changes the box said, in order (one log line each).
    pub state_changes: Vec<String>,
    /// Switches of the simulated status LED (`--status-led sim`; 0 otherwise).
    pub led_switches: u64,
    /// Configuration reloads applied (SIGHUP), and refused.
    pub reloads: u64,
    pub reloads_refused: u64,
    /// The refinement's subject calibration at the end (`None` without refinement), and the
    /// loads and resets applied.
    pub subject: Option<democap_core::refine::SubjectCalibration>,
    pub subject_loads: u64,
    pub subject_resets: u64,
}

/// The camera poses in use and what `/status` says of them.
struct CalibrationState {
    models: Vec<CameraModel>,
    summary: String,
    grades: Vec<String>,
    /// False when a calibration is configured but its file does not exist yet.
    calibrated: bool,
    /// The rig's cameras (bit c: camera id c): the calibration file's, with the ones on
    /// the bus or simulated; a camera of the file missing from the start is one of them.
    rig_cameras: u8,
}

/// The camera ids below 8 of `ids`, as bits.
fn camera_bits(ids: impl IntoIterator<Item = u8>) -> u8 {
    ids.into_iter()
        .filter(|id| *id < 8)
        .fold(0u8, |bits, id| bits | (1 << id))
}

/// The calibration at `path` over the rig's `nominal` cameras; without a path, the
/// simulated rig's exact poses. A configured file that does not exist is not an error: the
/// box streams with the nominal poses, says it is uncalibrated and flags its frames. A file
/// that exists but cannot be read or parsed, or was made with other cameras, is.
fn load_calibration(
    path: Option<&std::path::Path>,
    nominal: &[CameraModel],
    serials: &[(u8, String)],
) -> Result<CalibrationState, AppError> {
    let nominal_cameras = camera_bits(nominal.iter().map(|m| m.id()));
    let Some(path) = path else {
        return Ok(CalibrationState {
            models: nominal.to_vec(),
            summary: "simulated rig (exact poses)".into(),
            grades: Vec::new(),
            calibrated: true,
            rig_cameras: nominal_cameras,
        });
    };
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Ok(CalibrationState {
                models: nominal.to_vec(),
                summary: format!(
                    "none: {} does not exist; streaming with the rig's nominal camera poses, \
                     frames flagged uncalibrated (run `democap calibrate`)",
                    path.display()
                ),
                grades: Vec::new(),
                calibrated: false,
                rig_cameras: nominal_cameras,
            });
        }
        Err(e) => return Err(AppError::Input(format!("{}: {e}", path.display()))),
    };
    let file = CalibrationFile::from_toml(&text)
        .map_err(|e| AppError::Config(format!("{}: {e}", path.display())))?;
    let connected: Vec<(u8, &str)> = serials.iter().map(|(i, s)| (*i, s.as_str())).collect();
    file.check_serials(&connected)
        .map_err(|e| AppError::Config(format!("{}: {e}", path.display())))?;
    let mut models = nominal.to_vec();
    for m in models.iter_mut() {
        if let Some(entry) = file.camera.iter().find(|c| c.id == m.id()) {
            *m = entry.model().map_err(|e| {
                AppError::Config(format!("{}: camera {}: {e}", path.display(), m.id()))
            })?;
        }
    }
    let grades = file
        .camera
        .iter()
        .map(|c| {
            format!(
                "camera {}: grade {} ({:.2} px)",
                c.id, c.grade, c.residual_px
            )
        })
        .collect();
    Ok(CalibrationState {
        models,
        summary: format!("{} (made {})", path.display(), file.date),
        grades,
        calibrated: true,
        rig_cameras: nominal_cameras | camera_bits(file.camera.iter().map(|c| c.id)),
    })
}

/// The settings a reload (SIGHUP) may change while the box runs.
#[derive(Debug, Clone, PartialEq)]
struct Live {
    udp: String,
    osc: String,
    record_dir: std::path::PathBuf,
    status_interval_secs: f64,
    status_lines: bool,
    calibration: Option<std::path::PathBuf>,
}

impl Live {
    fn of(settings: &crate::config::Settings) -> Self {
        let a = &settings.args;
        Self {
            udp: a.udp.clone(),
            osc: a.osc.clone(),
            record_dir: a.record_dir.clone(),
            status_interval_secs: a.status_interval_secs,
            status_lines: settings
                .status_lines
                .unwrap_or_else(|| std::env::var_os("JOURNAL_STREAM").is_none()),
            calibration: a.calibration.clone(),
        }
    }
}

/// What a reload prepared; nothing of it is applied until all of it succeeded.
struct Reloaded {
    live: Live,
    swap: OutputSwap,
    calibration: Option<CalibrationState>,
    /// What changes, in words.
    applied: Vec<String>,
    /// Settings that changed in the file but need a restart.
    restart: Vec<&'static str>,
}

/// Re-reads the configuration (the same flags, the file as it is now) and prepares what
/// can change without a restart: new sockets, the calibration. Any error refuses it whole.
fn prepare_reload(
    cli: &RunArgs,
    running: &crate::config::Settings,
    live: &Live,
    nominal: &[CameraModel],
    serials: &[(u8, String)],
) -> Result<Reloaded, AppError> {
    let new = crate::config::settings(cli)?;
    let (a, r) = (&new.args, &running.args);
    let mut restart = Vec::new();
    if a.rig != r.rig
        || a.seed != r.seed
        || a.no_noise != r.no_noise
        || a.motion != r.motion
        || a.motion_index != r.motion_index
    {
        restart.push("rig");
    }
    if a.cameras != r.cameras || a.camera_mode != r.camera_mode || a.board != r.board {
        restart.push("rig.cameras/camera_mode/board");
    }
    if new.model != running.model
        || a.view_threads != r.view_threads
        || a.no_refine != r.no_refine
        || a.subject != r.subject
        || new.refine != running.refine
        || new.model_pool_mib != running.model_pool_mib
    {
        restart.push("model");
    }
    if a.http != r.http {
        restart.push("output.http");
    }
    if a.discovery != r.discovery {
        restart.push("output.discovery");
    }
    if a.multicast_ttl != r.multicast_ttl {
        restart.push("output.multicast_ttl");
    }
    if a.status_led != r.status_led {
        restart.push("output.status_led");
    }
    if new.scheduling != running.scheduling {
        restart.push("scheduling");
    }
    let next = Live::of(&new);
    let mut swap = OutputSwap::default();
    let mut applied = Vec::new();
    let sender = |flag: &str, value: &str| -> Result<Option<PoseSender>, AppError> {
        match parse_addr(flag, value)? {
            Some(dest) => Ok(Some(
                PoseSender::new(dest, r.multicast_ttl).map_err(AppError::Config)?,
            )),
            None => Ok(None),
        }
    };
    if next.udp != live.udp {
        swap.sender = Some(sender("output.udp", &next.udp)?);
        applied.push(format!("udp {} -> {}", live.udp, next.udp));
    }
    if next.osc != live.osc {
        swap.osc = Some(sender("output.osc", &next.osc)?);
        applied.push(format!("osc {} -> {}", live.osc, next.osc));
    }
    if next.record_dir != live.record_dir {
        swap.record_dir = Some(next.record_dir.clone());
        applied.push(format!(
            "record_dir {} -> {}",
            live.record_dir.display(),
            next.record_dir.display()
        ));
    }
    if next.status_interval_secs != live.status_interval_secs {
        applied.push(format!(
            "status_interval_secs {} -> {}",
            live.status_interval_secs, next.status_interval_secs
        ));
    }
    if next.status_lines != live.status_lines {
        applied.push(format!(
            "status_lines {} -> {}",
            live.status_lines, next.status_lines
        ));
    }
    // The calibration is read again even at the same path: it may have been redone.
    let calibration = if next.calibration.is_some() || live.calibration.is_some() {
        let c = load_calibration(next.calibration.as_deref(), nominal, serials)?;
        applied.push(format!("calibration: {}", c.summary));
        Some(c)
    } else {
        None
    };
    Ok(Reloaded {
        live: next,
        swap,
        calibration,
        applied,
        restart,
    })
}

/// Frames out: UDP, OSC and the recorder, on the thread that finishes frames.
struct Emitter {
    sender: Option<PoseSender>,
    osc: Option<(PoseSender, [u8; MAX_OSC_BYTES])>,
    recorder: Option<Recorder>,
    recorded_total: u64,
    record_dir: std::path::PathBuf,
    datagram: [u8; democap_core::wire::MAX_DATAGRAM_BYTES],
    shared: Arc<Shared>,
    stats: Arc<Mutex<EmitStats>>,
}

impl Emitter {
    /// Recording on/off as the control endpoint asked (starting and stopping allocate; the
    /// per-frame path does not).
    fn follow_recording_request(&mut self) {
        let want = self.shared.recording_requested.load(Ordering::Relaxed);
        if want && self.recorder.is_none() {
            with_role(Role::Other, || {
                let unix = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_secs());
                match Recorder::start(&self.record_dir, unix) {
                    Ok(r) => {
                        eprintln!("democap: recording to {}", r.path.display());
                        self.recorder = Some(r);
                    }
                    Err(e) => {
                        eprintln!("democap: cannot record: {e}");
                        self.shared
                            .recording_requested
                            .store(false, Ordering::Relaxed);
                    }
                }
            });
        } else if !want && self.recorder.is_some() {
            with_role(Role::Other, || self.stop_recording());
        }
    }

    fn stop_recording(&mut self) {
        if let Some(r) = self.recorder.take() {
            let path = r.path.clone();
            match r.stop() {
                Ok(n) => {
                    self.recorded_total += n;
                    eprintln!("democap: recorded {n} frames to {}", path.display());
                }
                Err(e) => eprintln!("democap: recording failed: {e}"),
            }
        }
    }

    /// Takes the outputs a reload prepared (on the capture thread, where the allocations
    /// are not counted); the old sockets close here.
    fn apply_output_swap(&mut self) {
        self.shared
            .output_swap_ready
            .store(false, Ordering::Relaxed);
        let swap = match self.shared.output_swap.lock() {
            Ok(mut g) => g.take(),
            Err(_) => None,
        };
        let Some(swap) = swap else { return };
        with_role(Role::Other, || {
            if let Some(sender) = swap.sender {
                self.sender = sender;
            }
            if let Some(osc) = swap.osc {
                self.osc = osc.map(|s| (s, [0u8; MAX_OSC_BYTES]));
            }
            if let Some(dir) = swap.record_dir {
                self.record_dir = dir;
            }
        });
    }

    /// Stamps `sent`, encodes, sends, records; returns the latency trigger -> sent.
    fn emit(&mut self, flags: u16, frame: &mut PoseFrame, clock: &MonotonicClock) -> u64 {
        if self.shared.output_swap_ready.load(Ordering::Relaxed) {
            self.apply_output_swap();
        }
        let sent_nanos = clock.now_nanos();
        let latency = sent_nanos.saturating_sub(frame.stamps.trigger_nanos);
        frame.stamps.sent_offset_nanos = latency.min(u32::MAX as u64) as u32;
        match encode_frame(flags, frame, &mut self.datagram) {
            Ok(bytes) => {
                if let Some(s) = self.sender.as_mut() {
                    s.send(bytes);
                }
                if let Some(r) = self.recorder.as_mut() {
                    r.record(bytes);
                }
            }
            Err(e) => eprintln!("democap: frame {}: {e}", frame.sequence),
        }
        if let Some((out, buf)) = self.osc.as_mut() {
            let unix_nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .ok();
            if let Ok(bytes) = osc::encode_joints(frame, osc::ntp_time_tag(unix_nanos), buf) {
                out.send(bytes);
            }
        }
        if let Ok(mut st) = self.stats.lock() {
            let processing = latency.saturating_sub(frame.stamps.last_frame_offset_nanos as u64);
            st.latency(latency, processing);
            st.emitted += 1;
            st.send_errors = self.sender.as_ref().map_or(0, |s| s.errors);
            st.recorder_drops = self.recorder.as_ref().map_or(0, |r| r.drops);
            st.recording = self.recorder.is_some();
            st.recorded_frames =
                self.recorded_total + self.recorder.as_ref().map_or(0, |r| r.queued);
        }
        latency
    }
}

/// Frame sets a hot thread runs before its allocations are counted.
pub const WARM_UP_FRAMES: u64 = 100;
/// Boxes in the capture -> solve hand-off: one being filled, one being solved, one waiting.
const HANDOFF_CAPACITY: usize = 3;

/// How long a `--lockstep` frame set waits for a camera's frame, and for a free place on
/// the way to the solve thread, before the run stops with an error naming which.
pub const LOCKSTEP_WAIT: Duration = Duration::from_secs(60);

/// The simulated rig's motion: `--motion`'s clip, placed as clip `--motion-index` of a
/// split made with `seed` (`ClipMotion::as_in_split`), in a loop; else the procedural walk.
fn sim_motion(args: &RunArgs, seed: u64) -> Result<Arc<dyn MotionSource>, AppError> {
    let Some(path) = &args.motion else {
        return Ok(Arc::new(ProceduralWalk::new(seed)));
    };
    if !path.is_file() {
        return Err(AppError::Input(format!(
            "--motion {}: no such file (a BVH clip, gzipped or not)",
            path.display()
        )));
    }
    let track = JointTrack::read(path).map_err(|e| AppError::Data(format!("--motion: {e}")))?;
    let frames = track.len();
    let clip = ClipMotion::as_in_split(track, seed, args.motion_index).looped();
    eprintln!(
        "democap: simulated motion {} ({frames} frames, {:.1} s, looped), worn and placed as \
         clip {} of a split made with seed {seed}: stature {:.0} mm, heading {:.0} degrees",
        path.display(),
        clip.duration_secs(),
        args.motion_index,
        clip.subject().stature_mm,
        clip.yaw_rad().to_degrees()
    );
    Ok(Arc::new(clip))
}

/// A reset or a calibration the control endpoint asked for, applied to the refinement
/// before the next frame set, and what `GET /subject` reads updated at once (before the
/// count the status shows, so a client that sees the count reads the new calibration);
/// the log line is said outside the counted hot loop.
fn follow_subject_requests(solver: &mut Solver, shared: &Shared) {
    let Some(r) = solver.refiner.as_mut() else {
        return;
    };
    let publish = |r: &Refiner| {
        if let Ok(mut g) = shared.subject.lock() {
            *g = Some(r.subject());
        }
    };
    if shared.subject_reset_requested.swap(false, Ordering::AcqRel) {
        r.forget_subject();
        publish(r);
        shared.subject_resets.fetch_add(1, Ordering::Relaxed);
        with_role(Role::Other, || {
            eprintln!("democap: subject calibration reset: the training template again");
        });
    }
    if shared.subject_load_ready.swap(false, Ordering::AcqRel) {
        let loaded = match shared.subject_load.lock() {
            Ok(mut g) => g.take(),
            Err(_) => None,
        };
        if let Some(s) = loaded {
            let result = r.set_subject(&s);
            if result.is_ok() {
                publish(r);
                shared.subject_loads.fetch_add(1, Ordering::Relaxed);
            }
            with_role(Role::Other, || match result {
                Ok(()) => eprintln!(
                    "democap: subject calibration loaded: {} of its markers taught",
                    s.taught_markers()
                ),
                Err(e) => eprintln!("democap: subject calibration refused: {e}"),
            });
        }
    }
}

/// The solve thread: model -> frame -> out, until the hand-off closes.
fn solve_loop(mut solver: Solver, handoff: Arc<Handoff<Job>>, mut emitter: Emitter) -> Emitter {
    let clock = MonotonicClock;
    let mut solved_here = 0u64;
    loop {
        let Some(mut job) = handoff.take(Duration::from_millis(100)) else {
            if handoff.is_closed() {
                break;
            }
            continue;
        };
        emitter.follow_recording_request();
        follow_subject_requests(&mut solver, &emitter.shared);
        let mut flags = job.flags;
        let before = crate::hot::MODEL_ALLOCATIONS.load(Ordering::Relaxed);
        let before_pool = crate::hot::POOL_ALLOCATIONS.load(Ordering::Relaxed);
        let t = Instant::now();
        let result = if job.normalization.is_some() {
            Some(solver.solve(&mut job))
        } else {
            None
        };
        let model_nanos = t.elapsed().as_nanos() as u64;
        let during = crate::hot::MODEL_ALLOCATIONS.load(Ordering::Relaxed) - before;
        let during_pool = crate::hot::POOL_ALLOCATIONS.load(Ordering::Relaxed) - before_pool;
        let solved = matches!(result, Some(Ok(())));
        if !solved {
            flags |= FLAG_NOT_SOLVED;
            job.frame.markers.clear();
            job.frame.joints.clear();
        }
        if let Some(Err(e)) = &result {
            // One line per failure kind would need state; the count is in the status.
            if let Ok(st) = emitter.stats.lock()
                && st.model_failures == 0
            {
                eprintln!("democap: model failed on frame {}: {e}", job.sequence);
            }
        }
        if solved
            && let Some(r) = solver.refiner.as_ref()
            && let Ok(mut g) = emitter.shared.subject.try_lock()
        {
            // A copy of fixed arrays: no allocation. A busy lock waits for the next set.
            *g = Some(r.subject());
        }
        let errors = if solved {
            solver.truth_errors(&job)
        } else {
            None
        };
        job.frame.stamps.solved_offset_nanos = (clock
            .now_nanos()
            .saturating_sub(job.frame.stamps.trigger_nanos))
        .min(u32::MAX as u64) as u32;
        emitter.emit(flags, &mut job.frame, &clock);
        if let Ok(mut st) = emitter.stats.lock() {
            if solved {
                st.solved += 1;
                st.model_nanos += model_nanos;
                st.measured_markers += u64::from(solver.last_refine.labelled);
                st.single_camera_markers += u64::from(solver.last_refine.labelled_single_camera);
                st.camera_lost_sets += u64::from(solver.last_refine.camera_lost());
                st.fitted_segments += u64::from(solver.last_refine.segments);
                st.subject_taught += u64::from(solver.last_refine.subject_taught);
                if solver.refiner.is_some() {
                    st.judged_sets += 1;
                    st.joint_confidence_sum += f64::from(solver.last_joint_confidence);
                }
                if let Some(e) = errors
                    && e.marker_mm.is_finite()
                    && e.joint_mm.is_finite()
                {
                    st.marker_error_mm_sum += f64::from(e.marker_mm);
                    st.joint_error_mm_sum += f64::from(e.joint_mm);
                    st.joints_within_50mm += u64::from(e.joints_within_50mm);
                    st.error_frames += 1;
                }
                if solved_here >= WARM_UP_FRAMES {
                    st.model_allocations_min = st.model_allocations_min.min(during);
                    st.model_allocations_max = st.model_allocations_max.max(during);
                    st.pool_allocations_min = st.pool_allocations_min.min(during_pool);
                    st.pool_allocations_max = st.pool_allocations_max.max(during_pool);
                }
            } else {
                st.not_solved += 1;
                if matches!(result, Some(Err(_))) {
                    st.model_failures += 1;
                }
            }
        }
        handoff.release(job);
        solved_here += 1;
        if solved_here == WARM_UP_FRAMES {
            set_role(Role::Hot);
            if let Ok(mut st) = emitter.stats.lock() {
                st.pool_carved_at_warm_up = crate::hot::POOL_CARVED_BYTES.load(Ordering::Relaxed);
            }
        }
    }
    set_role(Role::Other);
    emitter
}

/// The line said when the coverage of the performer changes (`Coverage`), with the
/// interval's mean joint confidence.
fn coverage_line(coverage: Coverage, mean_joint_confidence: f32) -> String {
    let pct = 100.0 * mean_joint_confidence;
    match coverage {
        Coverage::Good => {
            format!("the performer is well covered (mean joint confidence {pct:.0} %)")
        }
        Coverage::Partial => format!(
            "the performer is partly covered (mean joint confidence {pct:.0} %): near the edge of the capture volume or partly hidden from the cameras; the unseen limbs are the model's guess"
        ),
        Coverage::Poor | Coverage::Unknown => format!(
            "the performer is poorly covered (mean joint confidence {pct:.0} %): outside the volume the cameras see well, or hidden from them; move towards the centre"
        ),
    }
}

/// Loads the configured model. `frame_rate_hz` sets the budget one run is held to at load
/// time: over it, a warning names the cost (and, for a known slow kernel, the fix).
fn load_model(
    choice: &ModelChoice,
    view_threads: u8,
    frame_rate_hz: f32,
) -> Result<Option<Solver>, AppError> {
    let to_app = |e: democap_model::ModelError| match e {
        democap_model::ModelError::Read { .. } => AppError::Input(e.to_string()),
        _ => AppError::Config(e.to_string()),
    };
    match choice {
        ModelChoice::Off => Ok(None),
        ModelChoice::File { path, sha256, auto } => {
            let mut model =
                PoseModel::load(path, sha256.as_deref(), Some(democap_model::KEYPOINTS))
                    .map_err(to_app)?;
            let kernels = model.kernel_report().kernels;
            say_loaded(&model, &kernels);
            // The rig's rate is validated in (0, 300] when it is loaded (a 0 would saturate
            // to no budget, not divide by zero).
            let budget_micros = (1e6 / f64::from(frame_rate_hz)) as u64;
            if let Some(w) =
                democap_model::speed_warning(&kernels, model.run_micros_at_load(), budget_micros)
            {
                eprintln!("democap: warning: {w}");
                if try_fp32_instead(*auto, sha256.is_some(), &kernels) {
                    model = fp32_if_faster(model);
                }
            }
            let path = model.path().to_path_buf();
            let path = &path;
            let mut solver = Solver::new(model);
            if view_threads == 2 {
                // The back view's thread allocates only inside model calls: tag it so.
                let tag: fn() = || set_role(Role::Model);
                solver.pair = Some(
                    democap_model::ViewPair::load(path, democap_model::KEYPOINTS, Some(tag))
                        .map_err(to_app)?,
                );
                eprintln!("democap: the two views run on two threads (democap-view1)");
            }
            Ok(Some(solver))
        }
    }
}

fn say_loaded(model: &PoseModel, kernels: &[String]) {
    eprintln!(
        "democap: model {} (sha256 {}), one run {:.1} ms at load on {}",
        model.path().display(),
        model.sha256().get(..16).unwrap_or(model.sha256()),
        model.run_micros_at_load() as f64 / 1e3,
        kernels.join(", ")
    );
}

/// Whether `--model auto`'s int8 model, over the frame budget, is worth replacing by the
/// fp32 file beside it: only when the model was found, not named (a named file, or one pinned
/// by its SHA-256, is what the user asked for), and only on the kernel whose slowness is
/// known to be the host's, not the model's ([`democap_model::SSE_AVX_MIXING_KERNEL`]).
pub(crate) fn try_fp32_instead(auto: bool, pinned: bool, kernels: &[String]) -> bool {
    auto && !pinned
        && kernels
            .iter()
            .any(|k| k == democap_model::SSE_AVX_MIXING_KERNEL)
}

/// The fp32 model beside `int8` when it loads and runs faster at load time, else `int8`;
/// either way says which and why.
fn fp32_if_faster(int8: PoseModel) -> PoseModel {
    let fp32_path = int8.path().with_file_name("democap-fp32.onnx");
    match PoseModel::load(&fp32_path, None, Some(democap_model::KEYPOINTS)) {
        Ok(fp32) if fp32.run_micros_at_load() < int8.run_micros_at_load() => {
            say_loaded(&fp32, &fp32.kernel_report().kernels);
            eprintln!(
                "democap: --model auto: running {} instead of {} on this host",
                fp32_path.display(),
                int8.path().display()
            );
            fp32
        }
        Ok(fp32) => {
            eprintln!(
                "democap: --model auto: {} is no faster here ({:.1} ms); keeping {}",
                fp32_path.display(),
                fp32.run_micros_at_load() as f64 / 1e3,
                int8.path().display()
            );
            int8
        }
        Err(e) => {
            eprintln!(
                "democap: warning: --model auto: {e}; keeping {}",
                int8.path().display()
            );
            int8
        }
    }
}

/// Each brought-up camera's id: the one the calibration file gives its serial, else its
/// place on the bus. (A camera the file does not know then meets the file's serial check,
/// which asks for a recalibration.)
fn camera_ids(calibration: Option<&std::path::Path>, serials: &[&str]) -> Vec<u8> {
    let known: Vec<(String, u8)> = calibration
        .and_then(|p| std::fs::read_to_string(p).ok())
        .and_then(|t| CalibrationFile::from_toml(&t).ok())
        .map(|f| f.camera.iter().map(|c| (c.serial.clone(), c.id)).collect())
        .unwrap_or_default();
    serials
        .iter()
        .enumerate()
        .map(|(i, s)| {
            known
                .iter()
                .find(|(serial, _)| serial == s)
                .map_or(i as u8, |(_, id)| *id)
        })
        .collect()
}

pub(crate) fn apply_scheduling(s: &crate::config::Scheduling, thread: &str) {
    if s.lock_memory
        && let Err(e) = democap_board::realtime::lock_memory()
    {
        eprintln!("democap: warning: cannot lock memory ({e}); running unlocked");
    }
    if s.realtime {
        match democap_board::realtime::set_fifo(s.priority) {
            Ok(()) => eprintln!("democap: {thread}: SCHED_FIFO priority {}", s.priority),
            Err(e) => eprintln!(
                "democap: warning: {thread}: no real-time scheduling ({e}); normal scheduling (grant CAP_SYS_NICE or LimitRTPRIO)"
            ),
        }
    }
}

pub fn run(cli: &RunArgs) -> Result<(), AppError> {
    run_with_report(cli).map(|_| ())
}

/// Runs the box and returns what it did.
pub fn run_with_report(cli: &RunArgs) -> Result<RunReport, AppError> {
    let settings = crate::config::settings(cli)?;
    let args = &settings.args;
    let udp = parse_addr("--udp", &args.udp)?;
    let http = parse_addr("--http", &args.http)?;
    let discovery = parse_addr("--discovery", &args.discovery)?;
    let osc = parse_addr("--osc", &args.osc)?;
    let cfg = load_rig(args)?;
    let faults = args
        .sim_fault
        .iter()
        .map(|f| Fault::parse(f))
        .collect::<Result<Vec<_>, _>>()?;
    if args.lockstep {
        if let Some(f) = args
            .sim_fault
            .iter()
            .zip(&faults)
            .find(|(_, f)| matches!(f, Fault::Unplug { .. }))
        {
            return Err(AppError::Config(format!(
                "--lockstep: --sim-fault {} brings the camera back after a wall-clock time, \
                 which a lockstep run does not keep; camN:stall@K (the camera gone from frame \
                 set K on) is the fault a lockstep run can replay",
                f.0
            )));
        }
        if let Some(ms) = args.set_deadline_ms {
            return Err(AppError::Config(format!(
                "--lockstep waits for every camera of every frame set: the set deadline \
                 --set-deadline-ms {ms} (rig.set_deadline_ms) does not apply; leave it out"
            )));
        }
    }
    let set_deadline = match args.set_deadline_ms {
        None if args.lockstep => LOCKSTEP_WAIT,
        None => Duration::from_secs_f64(0.9 / cfg.frame_rate_hz as f64),
        Some(ms) if ms.is_finite() && ms > 0.0 && ms <= 10_000.0 => {
            Duration::from_secs_f64(ms / 1e3)
        }
        Some(ms) => {
            return Err(AppError::Config(format!(
                "--set-deadline-ms {ms}: must be above 0 and at most 10000"
            )));
        }
    };
    let mut solver = load_model(&settings.model, args.view_threads, cfg.frame_rate_hz)?;
    let mut subject_loaded = false;
    if args.subject.is_some() && (solver.is_none() || args.no_refine) {
        return Err(AppError::Config(
            "--subject (model.subject) needs the refinement: a model, without --no-refine".into(),
        ));
    }
    if let Some(s) = solver.as_mut() {
        s.refiner = (!args.no_refine).then(|| Box::new(Refiner::new(settings.refine)));
        if let (Some(path), Some(r)) = (&args.subject, s.refiner.as_mut()) {
            match crate::subject::load(path)? {
                Some(subject) => {
                    r.set_subject(&subject).map_err(|e| {
                        AppError::Data(format!("subject calibration {}: {e}", path.display()))
                    })?;
                    subject_loaded = true;
                    eprintln!(
                        "democap: subject calibration {}: {} of its markers taught",
                        path.display(),
                        subject.taught_markers()
                    );
                }
                None => eprintln!(
                    "democap: subject calibration {} does not exist yet: learning this \
                     performer from the training template (POST /subject/save writes it)",
                    path.display()
                ),
            }
        }
        s.fail_every = faults.iter().find_map(|f| match f {
            Fault::ModelFail { every } => Some(*every),
            _ => None,
        });
    }
    if solver.is_some() && settings.model_pool_mib > 0 {
        match crate::alloc::reserve_model_pool((settings.model_pool_mib as usize) << 20) {
            Ok(()) => eprintln!(
                "democap: {} MiB reserved for the model's calls",
                settings.model_pool_mib
            ),
            // A second run in one process (tests) keeps the first run's pool.
            Err(crate::alloc::PoolError::AlreadyReserved) => {}
            Err(e) => {
                return Err(AppError::Config(format!(
                    "model.pool_mib = {}: {e}; lower it, or 0 for no pool",
                    settings.model_pool_mib
                )));
            }
        }
    }
    // Start-up discovery: the D415s on the bus (sysfs), and which cameras this run uses.
    let on_bus = democap_board::usb::enumerate(&democap_board::usb::sysfs_root());
    let listed = || {
        on_bus
            .iter()
            .map(|c| format!("port {} serial {}", c.port_path, c.serial))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let real = match args.cameras.as_str() {
        "sim" => None,
        "auto" | "d415" => {
            let required = args.cameras == "d415";
            if on_bus.is_empty() {
                if required {
                    return Err(AppError::Unavailable(format!(
                        "rig.cameras = \"d415\", but there is no D415 on the bus (USB 8086:0ad3 \
                         under {}): plug them in, or use --cameras sim",
                        democap_board::usb::sysfs_root().display()
                    )));
                }
                eprintln!(
                    "democap: no D415 on the bus (USB 8086:0ad3 under {})",
                    democap_board::usb::sysfs_root().display()
                );
                None
            } else if solver.is_none() {
                if required {
                    return Err(AppError::Config(
                        "--model off streams the simulator's truth: real cameras need the model"
                            .into(),
                    ));
                }
                eprintln!(
                    "democap: {} D415 on the bus ({}), not used: --model off streams the \
                     simulator's truth",
                    on_bus.len(),
                    listed()
                );
                None
            } else {
                let setup = crate::real::CameraSetup::parse(&args.camera_mode)
                    .map_err(|e| AppError::Config(format!("rig.camera_mode: {e}")))?;
                let profile = BoardProfile::builtin(&args.board).map_err(AppError::Config)?;
                let (up, failed) = crate::real::bring_up_all(&on_bus, &setup);
                for f in &failed {
                    eprintln!("democap: left out: {f}");
                }
                if up.is_empty() {
                    let why = format!(
                        "{} D415 on the bus ({}), none could be brought up: {}",
                        on_bus.len(),
                        listed(),
                        failed.join("; ")
                    );
                    if required {
                        return Err(AppError::Unavailable(why));
                    }
                    eprintln!("democap: {why}");
                    None
                } else {
                    // Without the trigger the slaves free-run: no synchronised capture.
                    let chip = democap_board::gpio::find_chip(&profile.gpiochip_label);
                    // The trigger read back on the loop-back line, where it is wired: its
                    // period jitter goes to /status.
                    let loopback = match (&chip, profile.loopback_line) {
                        (Ok(chip), Some(line)) => {
                            match democap_board::gpio::LoopbackMonitor::start(
                                chip,
                                line,
                                setup.mode.fps as f32,
                            ) {
                                Ok(m) => Some(m),
                                Err(e) => {
                                    eprintln!("democap: trigger loop-back unavailable: {e}");
                                    None
                                }
                            }
                        }
                        _ => None,
                    };
                    let trigger = chip
                        .and_then(|chip| {
                            democap_board::gpio::GpioTrigger::new(
                                &chip,
                                profile.trigger_line,
                                setup.mode.fps as f32,
                            )
                        })
                        .map_err(|e| {
                            AppError::Unavailable(format!(
                                "the trigger ({} {} line {}): {e}",
                                profile.name, profile.gpiochip_label, profile.trigger_line
                            ))
                        })?;
                    Some((up, trigger, setup, failed, loopback))
                }
            }
        }
        other => {
            return Err(AppError::Config(format!(
                "rig.cameras = {other:?}: expected \"auto\", \"sim\" or \"d415\""
            )));
        }
    };
    match &real {
        Some((up, _, setup, _, _)) => eprintln!(
            "democap: {} D415 streaming at {}x{} {} Hz, trigger on {} line {}",
            up.len(),
            setup.mode.width,
            setup.mode.height,
            setup.mode.fps,
            args.board,
            BoardProfile::builtin(&args.board).map_or(0, |p| p.trigger_line)
        ),
        None => eprintln!(
            "democap: running the simulated rig: {} cameras at {} Hz, seed {}",
            cfg.cameras.len(),
            cfg.frame_rate_hz,
            cfg.seed
        ),
    }
    let shared = Arc::new(Shared {
        subject_file: args.subject.clone(),
        ..Shared::default()
    });
    if let Some(r) = solver.as_ref().and_then(|s| s.refiner.as_ref())
        && let Ok(mut g) = shared.subject.lock()
    {
        *g = Some(r.subject());
        if subject_loaded {
            shared.subject_loads.store(1, Ordering::Relaxed);
        }
    }
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone())
            .map_err(|e| AppError::Internal(format!("cannot install signal handler: {e}")))?;
    }
    // SIGHUP: re-read the configuration at the next frame set (see `prepare_reload`).
    let reload_requested = Arc::new(std::sync::atomic::AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGHUP, reload_requested.clone())
        .map_err(|e| AppError::Internal(format!("cannot install the SIGHUP handler: {e}")))?;
    let led_choice = LedChoice::parse(&args.status_led).map_err(AppError::Config)?;
    let mut live = Live::of(&settings);
    let model_json = match &settings.model {
        ModelChoice::Off => serde_json::json!("off (simulator truth)"),
        ModelChoice::File { path, .. } => serde_json::json!({
            // The file running (`--model auto` may have put the fp32 one in its place).
            "path": solver.as_ref().map_or(path.as_path(), |s| s.model.path()).display().to_string(),
            "sha256": solver.as_ref().map(|s| s.model.sha256().to_string()),
        }),
    };
    let config_json = serde_json::json!({
        "source": if real.is_some() { "D415s" } else { "simulated rig" },
        "cameras_on_bus": on_bus.iter().map(|c| serde_json::json!({"port": c.port_path, "serial": c.serial, "speed_mbps": c.speed_mbps, "nodes": c.depth_nodes})).collect::<Vec<_>>(),
        "cameras_left_out": real.as_ref().map_or(Vec::new(), |r| r.3.clone()),
        "camera_mode": args.camera_mode,
        "board": args.board,
        "frame_rate_hz": real.as_ref().map_or(cfg.frame_rate_hz, |r| r.2.mode.fps as f32),
        "seed": cfg.seed,
        "cameras": cfg.cameras.iter().map(|c| serde_json::json!({"id": c.id, "name": c.name, "position_mm": c.position_mm})).collect::<Vec<_>>(),
        "model": model_json,
        "udp": args.udp,
        "http": args.http,
        "discovery": args.discovery,
        "record_dir": args.record_dir,
        "scheduling": {"realtime": settings.scheduling.realtime, "priority": settings.scheduling.priority, "lock_memory": settings.scheduling.lock_memory},
    });
    if let Ok(mut c) = shared.config_json.lock() {
        *c = config_json.to_string();
    }
    let mut http_port = 0;
    if let Some(addr) = http {
        let bound = start_http(addr, shared.clone()).map_err(AppError::Config)?;
        http_port = bound.port();
        eprintln!("democap: control endpoint on http://{bound}/status");
    }
    if let Some(addr) = discovery {
        let reply = serde_json::json!({
            "name": "democap",
            "version": env!("CARGO_PKG_VERSION"),
            "protocol": 1,
            "pose_destination": args.udp,
            "http_port": http_port,
        })
        .to_string();
        let bound = start_discovery(addr, reply, shared.clone()).map_err(AppError::Config)?;
        eprintln!("democap: answering discovery on {bound}");
    }
    let sender = match udp {
        Some(dest) => {
            eprintln!("democap: streaming pose frames to {dest}");
            Some(PoseSender::new(dest, args.multicast_ttl).map_err(AppError::Config)?)
        }
        None => None,
    };
    let osc_out = match osc {
        Some(dest) => {
            eprintln!("democap: sending OSC joints to {dest}");
            Some((
                PoseSender::new(dest, args.multicast_ttl).map_err(AppError::Config)?,
                [0u8; MAX_OSC_BYTES],
            ))
        }
        None => None,
    };
    let emit_stats = Arc::new(Mutex::new(EmitStats::default()));
    let mut emitter = Some(Emitter {
        sender,
        osc: osc_out,
        recorder: None,
        recorded_total: 0,
        record_dir: args.record_dir.clone(),
        datagram: [0u8; democap_core::wire::MAX_DATAGRAM_BYTES],
        shared: shared.clone(),
        stats: emit_stats.clone(),
    });
    let seed = cfg.seed;
    let mut frame_rate_hz = cfg.frame_rate_hz;
    // The simulated rig's own options, refused before anything is read for them when the
    // D415s are in use.
    if let Some((up, ..)) = &real {
        for (asked, flag) in [
            (args.motion.is_some(), "--motion (rig.motion)"),
            (args.lockstep, "--lockstep"),
        ] {
            if asked {
                return Err(AppError::Config(format!(
                    "{flag} drives the simulated rig, but this run uses the {} D415s on the \
                     bus: add --cameras sim (rig.cameras = \"sim\")",
                    up.len()
                )));
            }
        }
    }
    let motion = sim_motion(args, seed)?;
    let mut rig = SimRig::new(cfg, motion).map_err(|e| AppError::Config(e.to_string()))?;
    let mut nominal_models = rig.camera_models();
    let mut serials: Vec<(u8, String)> = nominal_models
        .iter()
        .map(|m| (m.id(), format!("SIM-{}", m.id())))
        .collect();
    let mut set_deadline = set_deadline;
    // The real rig: its cameras' factory intrinsics, in the nominal rig's poses until the
    // calibration says where they are; its serials; its rate.
    let mut real_rig = None;
    let mut loopback = None;
    if let Some((up, trigger, setup, _failed, monitor)) = real {
        loopback = monitor;
        // Camera ids: the calibration file's, by serial, so a rig that starts with a camera
        // missing keeps its numbering; else the order on the bus.
        let bus_serials: Vec<&str> = up.iter().map(|(usb, _)| usb.serial.as_str()).collect();
        let ids = camera_ids(args.calibration.as_deref(), &bus_serials);
        let rig_poses = nominal_models.clone();
        nominal_models = up
            .iter()
            .zip(&ids)
            .map(|((_, s), id)| {
                let pose = rig_poses
                    .iter()
                    .find(|m| m.id() == *id)
                    .map_or(glam::Affine3A::IDENTITY, |m| *m.world_from_camera());
                CameraModel::new(*id, s.camera.intrinsics(), pose)
            })
            .collect::<Result<_, _>>()
            .map_err(|e| AppError::Internal(format!("camera model: {e:?}")))?;
        serials = up
            .iter()
            .zip(&ids)
            .map(|((usb, _), id)| (*id, usb.serial.clone()))
            .collect();
        frame_rate_hz = setup.mode.fps as f32;
        if args.set_deadline_ms.is_none() {
            set_deadline = Duration::from_secs_f64(0.9 / f64::from(frame_rate_hz));
        }
        real_rig = Some((up, trigger, setup));
    }
    let CalibrationState {
        mut models,
        summary: mut calibration_summary,
        grades: mut calibration_grades,
        mut calibrated,
        rig_cameras,
    } = load_calibration(args.calibration.as_deref(), &nominal_models, &serials)?;
    if let Some(r) = solver.as_mut().and_then(|s| s.refiner.as_mut()) {
        // A camera of the calibration missing from the start is the rig's too: the
        // refinement counts it silent from the first set (`[refine] camera_lost_sets`).
        r.add_rig_cameras(rig_cameras);
        // The rig's rate (the real cameras' mode, else the simulated rig's): the
        // refinement's settings counted in frame sets keep their seconds.
        r.set_frame_rate_hz(frame_rate_hz)
            .map_err(|e| AppError::Config(e.to_string()))?;
        if frame_rate_hz != democap_core::refine::REFERENCE_RATE_HZ {
            let rated = r.rated();
            eprintln!(
                "democap: refinement at {frame_rate_hz} Hz (its settings counted in frame sets \
                 chosen at {} Hz, kept in seconds): the model's smoothing alpha {:.3} beta {:.3}, \
                 the limbs' random change {:.2} mm a set, a camera lost after {} sets",
                democap_core::refine::REFERENCE_RATE_HZ,
                rated.model_filter_alpha,
                rated.model_filter_beta,
                rated.limb_filter_process_mm,
                rated.camera_lost_sets
            );
        }
    }
    if args.calibration.is_some() {
        eprintln!("democap: using calibration {calibration_summary}");
    }
    apply_scheduling(&settings.scheduling, "democap-capture");
    // The solve thread, when there is a model.
    let handoff = Arc::new(Handoff::new(HANDOFF_CAPACITY, Job::boxed));
    let solve_thread = match solver.take() {
        Some(solver) => {
            let h = handoff.clone();
            let Some(e) = emitter.take() else {
                return Err(AppError::Internal("emitter missing".into()));
            };
            let sched = settings.scheduling;
            Some(
                std::thread::Builder::new()
                    .name("democap-solve".into())
                    .spawn(move || {
                        apply_scheduling(&sched, "democap-solve");
                        solve_loop(solver, h, e)
                    })
                    .map_err(|e| {
                        AppError::Internal(format!("cannot start the solve thread: {e}"))
                    })?,
            )
        }
        None => None,
    };
    let source = match (&real_rig, solve_thread.is_some()) {
        (Some(_), _) => "D415s, poses from the model",
        (None, true) => "simulated rig, poses from the model",
        (None, false) => "simulated rig (pose = simulator truth)",
    };
    let mut bump = BumpMonitor::new(models.clone());
    let mut grouper = FrameGrouper::new(frame_rate_hz);
    let mut sync_misses = vec![0u64; models.len()];
    let mut bump_said: Vec<String> = Vec::new();
    // The camera threads; with real cameras, the hot-plug thread that brings a lost one back.
    let hotplug_stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let hotplug_said = Arc::new(Mutex::new(Vec::new()));
    let (names, cams, mut gpio_trigger, hotplug) = match real_rig {
        Some((up, trigger, setup)) => {
            if !faults.iter().all(|f| matches!(f, Fault::ModelFail { .. })) {
                return Err(AppError::Config(
                    "--sim-fault camN:... needs the simulated rig (--cameras sim)".into(),
                ));
            }
            let names: Vec<String> = up
                .iter()
                .map(|(usb, _)| format!("{} {}", usb.port_path, usb.serial))
                .collect();
            let ports: Vec<String> = up.iter().map(|(usb, _)| usb.port_path.clone()).collect();
            let cameras: Vec<_> = up.into_iter().map(|(_, s)| s.camera).collect();
            let (cams, rejoin) = CameraThreads::start_scheduled(
                cameras,
                &faults,
                WARM_UP_FRAMES,
                Some(settings.scheduling),
            )?;
            let watcher = democap_board::usb::BusWatcher::new(
                &democap_board::usb::sysfs_root(),
                Duration::from_secs(1),
                true,
            );
            let hotplug = crate::real::spawn_rejoin(
                watcher,
                crate::real::slots(ports, rejoin, &cams.counters),
                move |slot, usb| {
                    let mut device = democap_board::d415::Device::arrived(&usb.port_path);
                    democap_board::bringup::bring_up(
                        slot as u8,
                        usb,
                        &mut device,
                        setup.mode,
                        &setup.settings,
                    )
                    .map(|s| s.camera)
                },
                hotplug_stop.clone(),
                hotplug_said.clone(),
            )
            .map_err(|e| AppError::Internal(format!("cannot start the hot-plug thread: {e}")))?;
            (names, cams, Some(trigger), Some(hotplug))
        }
        None => {
            let names: Vec<String> = rig.cameras.iter().map(|c| c.name().to_string()).collect();
            let (cams, _rejoin) = CameraThreads::start_scheduled(
                std::mem::take(&mut rig.cameras),
                &faults,
                WARM_UP_FRAMES,
                Some(settings.scheduling),
            )?;
            (names, cams, None, None)
        }
    };
    let simulated = gpio_trigger.is_none();
    let mut collected: Vec<Collected> = (0..cams.len()).map(|_| Collected::Missing).collect();
    let mut late_frames = vec![0u64; cams.len()];
    let mut missing_frames = vec![0u64; cams.len()];
    let mut incomplete_sets = 0u64;
    let mut camera_events = vec![(0u64, 0u64); cams.len()];
    // Health, one log line per change, and the status LED on a thread of its own.
    let mut health = HealthMonitor::new(models.len());
    let led_stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut sim_led = None;
    // What /status says of the LED (the simulated one reports its own state instead).
    let mut led_shown = "off".to_string();
    let led_thread = match &led_choice {
        LedChoice::Off => None,
        LedChoice::Sim => {
            let led = democap_sim::SimLed::new();
            sim_led = Some(led.record());
            Some(spawn_led(led, health.state.clone(), led_stop.clone()))
        }
        // A missing LED must not stop the capture: said once, shown in /status.
        LedChoice::Gpio { chip_label, line } => match democap_board::gpio::find_chip(chip_label)
            .and_then(|chip| democap_board::gpio::GpioLed::new(&chip, *line))
        {
            Ok(led) => {
                led_shown = format!("gpio {chip_label}:{line}");
                Some(spawn_led(led, health.state.clone(), led_stop.clone()))
            }
            Err(e) => {
                let why = format!(
                    "unavailable ({e}); running without it: fix output.status_led \
                     ({chip_label}:{line})"
                );
                eprintln!("democap: status LED {why}");
                led_shown = why;
                None
            }
        },
    }
    .transpose()
    .map_err(|e| AppError::Internal(format!("cannot start the LED thread: {e}")))?;
    let led_text = |sim: &Option<Arc<democap_sim::LedRecord>>| match sim {
        Some(r) => format!(
            "sim: {}, {} switches",
            if r.on.load(Ordering::Relaxed) {
                "lit"
            } else {
                "dark"
            },
            r.switches.load(Ordering::Relaxed)
        ),
        None => led_shown.clone(),
    };
    let (mut reloads, mut reloads_refused, mut last_reload) = (0u64, 0u64, String::new());
    let (mut solved_at_status, mut failures_at_status) = (0u64, 0u64);
    // The refinement's judged sets and summed joint confidences at the last status, and
    // the coverage it said last.
    let (mut judged_at_status, mut confidence_at_status) = (0u64, 0.0f64);
    let (mut coverage_now, mut coverage_said) = (Coverage::Unknown, Coverage::Unknown);
    let mut pipe = Box::new(CloudPipeline::new(PipelineConfig::default(), rig.volume));
    let clock = MonotonicClock;
    let start = clock.now_nanos();
    let wall = Instant::now();
    let period = Duration::from_secs_f64(1.0 / frame_rate_hz as f64);
    let mut interval = Duration::from_secs_f64(live.status_interval_secs);
    let mut next_status = wall + interval;
    let mut last_status = wall;
    let mut acc = Interval {
        errors_mm: Vec::with_capacity(MARKER_COUNT * 4096),
        ..Interval::default()
    };
    let mut camera_failures = vec![0u64; models.len()];
    let mut frame = PoseFrame::new(0);
    let mut total = 0u64;
    let mut last_emitted = 0u64;
    let mut last_dropped = 0u64;
    // systemd (Type=notify): READY=1 once the loop runs, WATCHDOG=1 from the loop.
    let notifier = Notifier::from_env().unwrap_or_else(|e| {
        eprintln!("democap: cannot reach systemd's notification socket ({e}); not notifying");
        Notifier::none()
    });
    let watchdog_every = notifier.watchdog_interval();
    let mut next_watchdog = Instant::now();
    let (mut published_at_ping, mut emitted_at_ping) = (0u64, 0u64);
    // Why a --lockstep run stopped before its end (a camera or the solve thread silent).
    let mut lockstep_failure: Option<String> = None;
    // A --lockstep run does not wait for a camera stalled by a fault (camN:stall@K) from set
    // K on: it is missing from those sets, as a set's deadline would find it.
    let stalled_from: Vec<Option<u64>> = (0..cams.len())
        .map(|slot| {
            faults.iter().find_map(|f| match f {
                Fault::Stall {
                    slot: s,
                    after_frames,
                } if *s == slot => Some(*after_frames),
                _ => None,
            })
        })
        .collect();
    while !stop.load(Ordering::Relaxed) && args.frames.is_none_or(|n| total < n) {
        // The GPIO trigger sleeps to its own absolute deadlines; the simulated one is paced
        // here.
        if !args.fast && !args.lockstep && simulated {
            let deadline = wall + period.mul_f64(total as f64);
            if let Some(wait) = deadline.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        if let Some(e) = emitter.as_mut() {
            e.follow_recording_request();
        }
        let trigger_nanos = clock.now_nanos();
        let pulse = match gpio_trigger.as_mut() {
            Some(t) => t
                .fire()
                .map_err(|e| AppError::Internal(format!("trigger: {e}")))?,
            None => rig
                .trigger
                .fire()
                .map_err(|e| AppError::Internal(format!("trigger: {e}")))?,
        };
        // The GPIO trigger waited for its deadline: the frame's trigger stamp is the pulse's
        // own (recorded as the line went high).
        let trigger_nanos = if simulated {
            trigger_nanos
        } else {
            pulse.time_nanos
        };
        grouper.pulse(pulse);
        let t0 = Instant::now();
        // Assemble this pulse's frame set: each camera's frame of this pulse (by its own
        // clock), until the deadline; older frames are late and dropped.
        let deadline = t0 + set_deadline;
        let stalled = |slot: usize| stalled_from[slot].is_some_and(|k| pulse.index >= k);
        for (slot, c) in collected.iter_mut().enumerate() {
            if args.lockstep && stalled(slot) {
                *c = Collected::Missing;
                continue;
            }
            let g = &mut grouper;
            let misses = &mut sync_misses[slot];
            *c = cams.collect(
                slot,
                deadline,
                |meta| match g.assign(slot, meta) {
                    Assignment::Pulse { index, .. } => index == pulse.index,
                    Assignment::Unmatched => {
                        *misses += 1;
                        false
                    }
                },
                &mut late_frames[slot],
            );
        }
        if args.lockstep
            && let Some(slot) = collected
                .iter()
                .enumerate()
                .position(|(slot, c)| matches!(c, Collected::Missing) && !stalled(slot))
        {
            lockstep_failure = Some(format!(
                "--lockstep: camera {slot} ({}) gave no frame for pulse {} within {} s",
                names.get(slot).map_or("?", String::as_str),
                pulse.index,
                LOCKSTEP_WAIT.as_secs()
            ));
            break;
        }
        let frames_nanos = clock.now_nanos();
        let t1 = Instant::now();
        let stats = {
            let mut inputs: heapless::Vec<CameraInput<'_>, 8> = heapless::Vec::new();
            let mut used = [false; 8];
            for (slot, c) in collected.iter().enumerate().take(8) {
                let Collected::Frame(buf) = c else { continue };
                let size = models[slot].intrinsics().size;
                let (Ok(ir), Ok(depth)) = (
                    IrFrame::new(size, buf.ir_pixels()),
                    DepthFrame::new(size, buf.depth_units_mm, buf.depth_pixels()),
                ) else {
                    continue;
                };
                used[slot] = inputs
                    .push(CameraInput {
                        camera: &models[slot],
                        ir,
                        depth,
                    })
                    .is_ok();
            }
            let mut stats = pipe.process(&inputs);
            // Back to camera slots: a camera with nothing for this set is Unavailable.
            let by_position = stats.cameras;
            let mut k = 0;
            for (slot, outcome) in stats.cameras.iter_mut().enumerate() {
                *outcome = if slot >= models.len() {
                    CameraOutcome::Absent
                } else if used[slot] {
                    k += 1;
                    by_position[k - 1]
                } else if matches!(collected[slot], Collected::Frame(_)) {
                    CameraOutcome::Unavailable(ErrorKind::BadFrame)
                } else if cams.is_lost(slot) {
                    CameraOutcome::Unavailable(ErrorKind::Disconnected)
                } else {
                    CameraOutcome::Unavailable(ErrorKind::Timeout)
                };
            }
            stats
        };
        let mut truths: [Option<&CameraTruth>; 8] = [None; 8];
        for (t, c) in truths.iter_mut().zip(collected.iter()) {
            // Real cameras have no truth.
            if simulated && let Collected::Frame(buf) = c {
                *t = Some(&buf.truth);
            }
        }
        let truths = &truths[..models.len().min(8)];
        let solved_nanos = clock.now_nanos();
        bump.add(pipe.observations().as_slice());
        let t2 = Instant::now();
        // Cameras, stamps and (without a model) the simulator's truth.
        truth_frame(&rig, &models, truths, &stats, total as u32, &mut frame);
        let mut flags = if simulated { FLAG_SIMULATED } else { 0 };
        if flags_incomplete(&stats, models.len()) {
            flags |= FLAG_INCOMPLETE;
        }
        if !calibrated {
            flags |= FLAG_UNCALIBRATED;
        }
        frame.stamps.trigger_nanos = trigger_nanos;
        frame.stamps.last_frame_offset_nanos = (frames_nanos - trigger_nanos) as u32;
        frame.stamps.solved_offset_nanos = (solved_nanos - trigger_nanos) as u32;
        let job = if emitter.is_some() {
            None
        } else if args.lockstep {
            let job = handoff.acquire_waiting(LOCKSTEP_WAIT);
            if job.is_none() {
                lockstep_failure = Some(format!(
                    "--lockstep: the solve thread took no frame set for {} s",
                    LOCKSTEP_WAIT.as_secs()
                ));
                break;
            }
            job
        } else {
            handoff.acquire()
        };
        if let Some(e) = emitter.as_mut() {
            e.emit(flags | FLAG_SIMULATED_TRUTH, &mut frame, &clock);
        } else if let Some(mut job) = job {
            job.sequence = total as u32;
            job.flags = flags;
            job.stats = stats;
            job.take_cloud(&pipe);
            job.has_truth = frame.markers.len() == MARKER_COUNT;
            for (dst, m) in job.truth_markers_mm.iter_mut().zip(frame.markers.iter()) {
                *dst = Vec3::from_array(m.position_mm);
            }
            for (dst, j) in job.truth_joints_mm.iter_mut().zip(frame.joints.iter()) {
                *dst = Vec3::from_array(j.position_mm);
            }
            job.frame.clone_from(&frame);
            job.frame.markers.clear();
            job.frame.joints.clear();
            handoff.publish(job);
        }
        let mut observable = [false; MARKER_COUNT];
        for t in truths.iter().flatten() {
            for (o, d) in observable.iter_mut().zip(t.drawn.iter()) {
                *o |= *d;
            }
        }
        let truth_markers = truths
            .iter()
            .flatten()
            .next()
            .map_or([Vec3::NAN; MARKER_COUNT], |t| t.markers_world_mm);
        let m = match_cloud(
            &truth_markers,
            &observable,
            pipe.cloud().points(),
            RECOVERY_GATE_MM,
        );
        acc.frames += 1;
        acc.observations += pipe.observations().len() as u64;
        acc.cloud_points += pipe.cloud().len() as u64;
        acc.observable += m.observable as u64;
        acc.recovered += m.recovered as u64;
        if acc.errors_mm.len() + MARKER_COUNT <= acc.errors_mm.capacity() {
            acc.errors_mm.extend(m.error_mm.iter().flatten());
        }
        for (slot, c) in stats.cameras.iter().take(models.len()).enumerate() {
            match c {
                CameraOutcome::Detected(s) => {
                    acc.per_camera_observations[slot] += s.observations as u64;
                    acc.per_camera_delivered[slot] += 1;
                }
                _ => {
                    acc.camera_failures += 1;
                    camera_failures[slot] += 1;
                }
            }
        }
        acc.empty += stats.empty as u64;
        acc.sim_nanos += (t1 - t0).as_nanos() as u64;
        let pipeline_nanos = (t2 - t1).as_nanos() as u64;
        acc.pipeline_nanos += pipeline_nanos;
        acc.pipeline_max_nanos = acc.pipeline_max_nanos.max(pipeline_nanos);
        if flags_incomplete(&stats, models.len()) {
            incomplete_sets += 1;
        }
        for (slot, c) in collected.iter_mut().enumerate() {
            match std::mem::replace(c, Collected::Missing) {
                Collected::Frame(buf) => cams.release(slot, buf),
                Collected::Missing => missing_frames[slot] += 1,
            }
        }
        total += 1;
        if reload_requested.swap(false, Ordering::Relaxed) {
            with_role(Role::Other, || {
                let _ = notifier.notify(
                    format!("RELOADING=1\nMONOTONIC_USEC={}", clock.now_nanos() / 1000).as_bytes(),
                );
                match prepare_reload(cli, &settings, &live, &nominal_models, &serials) {
                    Ok(r) => {
                        if let Some(c) = r.calibration {
                            models = c.models;
                            calibration_summary = c.summary;
                            calibration_grades = c.grades;
                            calibrated = c.calibrated;
                            bump = BumpMonitor::new(models.clone());
                            bump_said.clear();
                        }
                        if let Ok(mut g) = shared.output_swap.lock() {
                            *g = Some(r.swap);
                            shared.output_swap_ready.store(true, Ordering::Relaxed);
                        }
                        interval = Duration::from_secs_f64(r.live.status_interval_secs);
                        next_status = next_status.min(Instant::now() + interval);
                        live = r.live;
                        reloads += 1;
                        last_reload = format!(
                            "applied: {}{}",
                            if r.applied.is_empty() {
                                "nothing changed".to_string()
                            } else {
                                r.applied.join("; ")
                            },
                            if r.restart.is_empty() {
                                String::new()
                            } else {
                                format!(
                                    "; changed but needs a restart (systemctl restart democap): {}",
                                    r.restart.join(", ")
                                )
                            }
                        );
                    }
                    Err(e) => {
                        reloads_refused += 1;
                        last_reload = format!("refused, the running configuration stays: {e}");
                    }
                }
                eprintln!("democap: reload {last_reload}");
                let _ = notifier.notify(b"READY=1");
            });
        }
        if total == 1 && notifier.is_active() {
            let _ = notifier.notify(b"READY=1");
            let status = format!("STATUS=streaming: {source}, {} cameras", models.len());
            let _ = notifier.notify(status.as_bytes());
            eprintln!("democap: told systemd the loop runs (READY=1)");
        }
        if let Some(every) = watchdog_every
            && Instant::now() >= next_watchdog
        {
            // Only while the whole loop moves: when frame sets went to the solve thread
            // since the last ping, it must have sent one too, or systemd is left to restart
            // a stuck solver.
            let emitted = emit_stats.lock().map_or(0, |st| st.emitted);
            let published = handoff.counters.pushed.load(Ordering::Relaxed);
            if published == published_at_ping || emitted > emitted_at_ping {
                let _ = notifier.notify(b"WATCHDOG=1");
            }
            (published_at_ping, emitted_at_ping) = (published, emitted);
            next_watchdog += every;
        }
        if total == WARM_UP_FRAMES {
            set_role(Role::Hot);
        }
        let now = Instant::now();
        let last_frame = args.frames == Some(total);
        if now >= next_status || last_frame {
            // The status report allocates (strings for the line and /status) once per
            // interval; it is not part of the per-frame path the allocation test counts.
            with_role(Role::Other, || {
                let said = bump.messages();
                if said != bump_said {
                    for m in said.iter().filter(|m| !bump_said.contains(m)) {
                        eprintln!("democap: {m}");
                    }
                    bump_said = said;
                }
                let elapsed = (clock.now_nanos() - start) as f64 / 1e9;
                let span = (now - last_status).as_secs_f64().max(1e-9);
                // A copy of the solve side's counters (fixed size, no allocation under the lock).
                let st = emit_stats.lock().map(|st| *st).unwrap_or_default();
                let window = &st.latencies[..st.len];
                let latency_max = st.max_nanos;
                let p50 = percentile_ms(window, 0.5);
                let p99 = percentile_ms(window, 0.99);
                let processing = &st.processing[..st.len];
                let (proc_p50, proc_p99) = (
                    percentile_ms(processing, 0.5),
                    percentile_ms(processing, 0.99),
                );
                let dropped = handoff.counters.dropped_oldest.load(Ordering::Relaxed);
                let emitted_now = st.emitted - last_emitted;
                // This interval's mean joint confidence and what it says of the coverage.
                let judged = st.judged_sets - judged_at_status;
                let joint_confidence = (judged > 0).then(|| {
                    ((st.joint_confidence_sum - confidence_at_status) / judged as f64) as f32
                });
                (judged_at_status, confidence_at_status) =
                    (st.judged_sets, st.joint_confidence_sum);
                let coverage = coverage_now.after(joint_confidence);
                coverage_now = coverage;
                if coverage != coverage_said && coverage != Coverage::Unknown {
                    health.say(coverage_line(coverage, joint_confidence.unwrap_or(0.0)));
                    coverage_said = coverage;
                }
                let model_line = if solve_thread.is_some() {
                    format!(
                        " processing p50={proc_p50:.2}ms p99={proc_p99:.2}ms out={:.1}/s model={:.2}ms measured={:.1} segments={:.1} confidence={} coverage={} err_markers={:.1}mm err_joints={:.1}mm not_solved={} drops={}",
                        emitted_now as f64 / span,
                        st.per_solved(st.model_nanos) / 1e6,
                        st.per_solved(st.measured_markers),
                        st.per_solved(st.fitted_segments),
                        joint_confidence.map_or("-".into(), |c| format!("{:.0}%", 100.0 * c)),
                        coverage.as_str(),
                        st.marker_error_mm_sum / st.error_frames.max(1) as f64,
                        st.joint_error_mm_sum / st.error_frames.max(1) as f64,
                        st.not_solved,
                        dropped - last_dropped
                    )
                } else {
                    String::new()
                };
                let mut counts = IntervalCounts {
                    frame_sets: acc.frames,
                    cameras: models.len(),
                    delivered: acc.per_camera_delivered,
                    calibrated,
                    camera_moved: !bump_said.is_empty(),
                    model_calls: 0,
                    model_failures: 0,
                    dropped: dropped - last_dropped,
                };
                if solve_thread.is_some() {
                    counts.model_calls =
                        (st.solved - solved_at_status) + (st.model_failures - failures_at_status);
                    counts.model_failures = st.model_failures - failures_at_status;
                }
                (solved_at_status, failures_at_status) = (st.solved, st.model_failures);
                // Cameras lost and back since the last interval, said once each.
                let mut lost = [false; 8];
                for (slot, c) in cams.counters.iter().enumerate().take(8) {
                    lost[slot] = c.lost.load(Ordering::Acquire);
                    let (losses, rejoins) = (
                        c.losses.load(Ordering::Relaxed),
                        c.rejoins.load(Ordering::Relaxed),
                    );
                    let seen = &mut camera_events[slot];
                    let name = names.get(slot).map_or("?", String::as_str);
                    if losses > seen.0 {
                        health.say(format!(
                            "camera {slot} ({name}): lost: {}; the others go on",
                            c.loss_reason()
                        ));
                    }
                    if rejoins > seen.1 {
                        health.say(format!("camera {slot} ({name}): rejoined"));
                    }
                    *seen = (losses, rejoins);
                }
                if !health.update(&counts, &names, &lost).is_empty() {
                    let status = format!(
                        "STATUS={}: {source}, {} cameras{}",
                        health.health().as_str(),
                        models.len(),
                        crate::field::reason_names(health.reasons())
                            .iter()
                            .map(|r| format!("; {r}"))
                            .collect::<String>()
                    );
                    let _ = notifier.notify(status.as_bytes());
                }
                last_emitted = st.emitted;
                last_dropped = dropped;
                if live.status_lines {
                    println!(
                        "{}{model_line}",
                        acc.line(elapsed, span, models.len(), (p50, p99))
                    );
                }
                // Publish without ever waiting for an HTTP client.
                if let Ok(mut s) = shared.status.try_lock() {
                    *s = Status {
                    name: "democap".into(),
                    version: env!("CARGO_PKG_VERSION").into(),
                    source: source.into(),
                    running_secs: elapsed,
                    frames: total,
                    fps: acc.frames as f64 / span,
                    latency_ms_p50: p50,
                    latency_ms_p99: p99,
                    latency_ms_max: latency_max as f64 / 1e6,
                    send_errors: st.send_errors,
                    recorder_drops: st.recorder_drops,
                    cameras: (0..models.len())
                        .map(|slot| CameraStatus {
                            id: models[slot].id(),
                            name: names[slot].clone(),
                            state: camera_state(&stats.cameras[slot]).1.into(),
                            observations_per_frame: acc.per_camera_observations[slot] as f64
                                / acc.frames.max(1) as f64,
                            failures: camera_failures[slot],
                            missing_sets: missing_frames[slot],
                            late_frames: late_frames[slot],
                            dropped_frames: cams.dropped(slot),
                            lost: cams.is_lost(slot),
                            losses: cams.counters[slot].losses.load(Ordering::Relaxed),
                            rejoins: cams.counters[slot].rejoins.load(Ordering::Relaxed),
                            last_loss: cams.counters[slot].loss_reason(),
                        })
                        .collect(),
                    sync: (0..models.len())
                        .filter_map(|slot| {
                            let h = grouper.health(slot)?;
                            Some(format!(
                                "camera {}: {:?}, drift {:+.1} ppm, last error {:.0} us, {} resyncs, {} frames off their pulse",
                                models[slot].id(),
                                h.state,
                                h.drift_ppm,
                                h.last_error_nanos as f64 / 1000.0,
                                h.resyncs,
                                sync_misses[slot]
                            ))
                        })
                        .chain(loopback.as_ref().map(|m| {
                            format!("trigger loop-back line {}: {}", m.line, m.jitter())
                        }))
                        .collect::<Vec<_>>()
                        .join("; "),
                    calibration: calibration_summary.clone(),
                    calibration_grades: calibration_grades.clone(),
                    bumps: bump_said.clone(),
                    recording: if st.recording { Some(args.record_dir.display().to_string()) } else { None },
                    recorded_frames: st.recorded_frames,
                    solved_frames: st.solved,
                    not_solved_frames: st.not_solved,
                    measured_markers_per_set: st.per_solved(st.measured_markers),
                    segments_per_set: st.per_solved(st.fitted_segments),
                    joint_confidence: joint_confidence.map(f64::from),
                    coverage: coverage.as_str().into(),
                    subject: shared.subject.lock().ok().and_then(|g| {
                        g.as_ref().map(|s| {
                            SubjectStatus::of(s, st.per_solved(st.subject_taught), &shared)
                        })
                    }),
                    model_failures: st.model_failures,
                    dropped_frame_sets: dropped,
                    state: health.health().as_str().into(),
                    state_reasons: crate::field::reason_names(health.reasons())
                        .into_iter()
                        .map(String::from)
                        .collect(),
                    led: led_text(&sim_led),
                    reloads,
                    last_reload: last_reload.clone(),
                };
                }
                acc.errors_mm.clear();
                let errors = std::mem::take(&mut acc.errors_mm);
                acc = Interval {
                    errors_mm: errors,
                    ..Interval::default()
                };
                last_status = now;
                next_status = now + interval;
            });
        }
    }
    set_role(Role::Other);
    let _ = notifier.notify(b"STOPPING=1");
    led_stop.store(true, Ordering::Relaxed);
    if let Some(t) = led_thread {
        let _ = t.join();
    }
    hotplug_stop.store(true, Ordering::Relaxed);
    if let Some(t) = hotplug {
        let _ = t.join();
    }
    handoff.close();
    let emitter = match solve_thread {
        Some(t) => t
            .join()
            .map_err(|_| AppError::Internal("the solve thread panicked".into()))?,
        None => emitter.ok_or_else(|| AppError::Internal("emitter missing".into()))?,
    };
    let mut emitter = emitter;
    emitter.stop_recording();
    shared.stop.store(true, Ordering::Relaxed);
    if let Some(why) = lockstep_failure {
        return Err(AppError::Internal(why));
    }
    let report = match emit_stats.lock() {
        Ok(st) => {
            let window = st.latencies[..st.len].to_vec();
            let processing = st.processing[..st.len].to_vec();
            RunReport {
                frame_sets: total,
                emitted: st.emitted,
                solved: st.solved,
                not_solved: st.not_solved,
                model_failures: st.model_failures,
                dropped_oldest: handoff.counters.dropped_oldest.load(Ordering::Relaxed),
                mean_model_ms: st.per_solved(st.model_nanos) / 1e6,
                marker_error_mm: st.marker_error_mm_sum / st.error_frames.max(1) as f64,
                joint_error_mm: st.joint_error_mm_sum / st.error_frames.max(1) as f64,
                joint_pck50: st.joints_within_50mm as f64
                    / (st.error_frames.max(1) * SCORED_JOINTS.len() as u64) as f64,
                truth_sets: st.error_frames,
                measured_markers_per_set: st.per_solved(st.measured_markers),
                single_camera_markers_per_set: st.per_solved(st.single_camera_markers),
                sets_with_a_camera_lost: st.camera_lost_sets,
                segments_per_set: st.per_solved(st.fitted_segments),
                mean_joint_confidence: if st.judged_sets == 0 {
                    f64::NAN
                } else {
                    st.joint_confidence_sum / st.judged_sets as f64
                },
                model_allocations_per_call: (
                    if st.model_allocations_min == u64::MAX {
                        0
                    } else {
                        st.model_allocations_min
                    },
                    st.model_allocations_max,
                ),
                model_pool_allocations_per_call: (
                    if st.pool_allocations_min == u64::MAX {
                        0
                    } else {
                        st.pool_allocations_min
                    },
                    st.pool_allocations_max,
                ),
                model_pool_carved_bytes: crate::hot::POOL_CARVED_BYTES.load(Ordering::Relaxed),
                model_pool_carved_bytes_at_warm_up: st.pool_carved_at_warm_up,
                latency_ms_p50: percentile_ms(&window, 0.5),
                latency_ms_p99: percentile_ms(&window, 0.99),
                latency_ms_max: st.max_nanos as f64 / 1e6,
                processing_ms_p50: percentile_ms(&processing, 0.5),
                processing_ms_p99: percentile_ms(&processing, 0.99),
                processing_ms_max: st.processing_max_nanos as f64 / 1e6,
                incomplete_sets,
                camera_missing: missing_frames.clone(),
                camera_late: late_frames.clone(),
                state_changes: health
                    .said
                    .iter()
                    .cloned()
                    .chain(hotplug_said.lock().map(|s| s.clone()).unwrap_or_default())
                    .collect(),
                led_switches: sim_led
                    .as_ref()
                    .map_or(0, |r| r.switches.load(Ordering::Relaxed)),
                reloads,
                reloads_refused,
                subject: shared.subject.lock().ok().and_then(|g| *g),
                subject_loads: shared.subject_loads.load(Ordering::Relaxed),
                subject_resets: shared.subject_resets.load(Ordering::Relaxed),
            }
        }
        Err(_) => RunReport {
            frame_sets: total,
            ..RunReport::default()
        },
    };
    eprintln!(
        "democap: stopped after {total} frame sets{}: {} sent, {} solved, {} not solved, {} dropped; \
         latency trigger->sent p50 {:.2} / p99 {:.2} / max {:.2} ms, last frame->sent p50 {:.2} / p99 {:.2} / max {:.2} ms",
        if stop.load(Ordering::Relaxed) {
            " (signal)"
        } else {
            ""
        },
        report.emitted,
        report.solved,
        report.not_solved,
        report.dropped_oldest,
        report.latency_ms_p50,
        report.latency_ms_p99,
        report.latency_ms_max,
        report.processing_ms_p50,
        report.processing_ms_p99,
        report.processing_ms_max,
    );
    if report.truth_sets > 0 {
        eprintln!(
            "democap: against the simulator's truth over {} solved sets{}: joints {:.2} mm \
             (the 17 scored, as democap-eval's MPJPE), {:.1} % within 50 mm, markers {:.2} mm",
            report.truth_sets,
            if args.lockstep {
                " (lockstep: every set, in order)"
            } else {
                ""
            },
            report.joint_error_mm,
            100.0 * report.joint_pck50,
            report.marker_error_mm
        );
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use democap_calib::file::CameraEntry;

    #[test]
    fn only_a_found_unpinned_model_on_the_known_slow_kernel_gives_way_to_fp32() {
        let slow = vec![democap_model::SSE_AVX_MIXING_KERNEL.to_string()];
        let vnni = vec!["avx512vnni_mmm_i32_16x16".to_string()];
        assert!(try_fp32_instead(true, false, &slow));
        // Named by the user, or pinned by its SHA-256: run what was asked for.
        assert!(!try_fp32_instead(false, false, &slow));
        assert!(!try_fp32_instead(true, true, &slow));
        // Slow for another reason: the fp32 model is not known to help.
        assert!(!try_fp32_instead(true, false, &vnni));
    }

    #[test]
    fn cameras_keep_the_calibrations_ids_when_one_is_missing_at_start_up() {
        let entry = |id: u8, serial: &str| CameraEntry {
            id,
            serial: serial.into(),
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            translation_mm: [0.0; 3],
            width: 848,
            height: 480,
            fx: 600.0,
            fy: 600.0,
            ppx: 424.0,
            ppy: 240.0,
            residual_px: 0.1,
            residual_mm: 0.5,
            samples: 100,
            covered_cells: 10,
            grade: "good".into(),
        };
        let file = CalibrationFile {
            format: 1,
            date: "2026-12-13T00:00:00Z".into(),
            reference_camera: 0,
            wand_length_rms_mm: 1.0,
            camera: vec![entry(0, "A"), entry(1, "B"), entry(2, "C"), entry(3, "D")],
        };
        let path = std::env::temp_dir().join(format!("democap-ids-{}.toml", std::process::id()));
        std::fs::write(&path, file.to_toml().unwrap()).unwrap();
        // Camera B is not on the bus: C and D keep 2 and 3.
        assert_eq!(camera_ids(Some(&path), &["A", "C", "D"]), [0, 2, 3]);
        // No file yet: the order on the bus.
        assert_eq!(camera_ids(None, &["C", "A"]), [0, 1]);
        // The rig the refinement is told: B too, though it is not on the bus, so that it
        // is counted lost from the start.
        let on_bus: Vec<CameraModel> = [entry(0, "A"), entry(2, "C"), entry(3, "D")]
            .iter()
            .map(|e| e.model().unwrap())
            .collect();
        let serials = [(0, "A".into()), (2, "C".into()), (3, "D".into())];
        let state = load_calibration(Some(&path), &on_bus, &serials).unwrap();
        assert_eq!(state.rig_cameras, 0b1111);
        let none = load_calibration(None, &on_bus, &serials).unwrap();
        assert_eq!(none.rig_cameras, 0b1101);
        let _ = std::fs::remove_file(&path);
    }
}
