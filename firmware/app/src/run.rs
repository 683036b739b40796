//! `democap run`: trigger -> cameras -> detection -> fusion -> T_N -> views, then a pose
//! frame per frame set over UDP, a status line every interval, the control endpoint and
//! discovery on their own threads.
//!
//! Until the model runs on the box (the model and hot-loop issues), the markers and joints
//! in the simulated rig's frames are the simulator's truth, flagged `FLAG_SIMULATED_TRUTH`,
//! so clients, recorders and exporters can be built and tested end to end.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use democap_board::MonotonicClock;
use democap_calib::bump::BumpMonitor;
use democap_calib::file::CalibrationFile;
use democap_core::body::{JOINT_COUNT, MARKER_COUNT};
use democap_core::osc::{self, MAX_OSC_BYTES};
use democap_core::pipeline::{CameraOutcome, CloudPipeline, FrameSetStats, PipelineConfig};
use democap_core::ports::{Clock, ErrorKind, Trigger};
use democap_core::sync::{Assignment, FrameGrouper};
use democap_core::wire::{
    CameraHealth, FLAG_INCOMPLETE, FLAG_SIMULATED, FLAG_SIMULATED_TRUTH, JointSample, MarkerSample,
    PoseFrame,
};
use democap_sim::body::BodyPose;
use democap_sim::eval::match_cloud;
use democap_sim::placement::joint_orientations;
use democap_sim::{NoiseConfig, ProceduralWalk, RigConfig, SimRig};
use glam::Vec3;

use crate::control::{CameraStatus, Shared, Status, start_discovery, start_http};
use crate::output::{PoseSender, Recorder, encode_frame};
use crate::{AppError, RunArgs};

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
fn truth_frame(rig: &SimRig, stats: &FrameSetStats, sequence: u32, frame: &mut PoseFrame) {
    *frame = PoseFrame::new(sequence);
    let truth = rig.cameras[0].truth();
    let pulse_nanos = truth.mid_exposure_nanos;
    for (slot, cam) in rig.cameras.iter().enumerate().take(8) {
        let (status, _, observations) = camera_state(&stats.cameras[slot]);
        let offset = cam.truth().mid_exposure_nanos as i64
            - rig.trigger.pulse_time_nanos(truth.pulse_index) as i64;
        let _ = frame.cameras.push(CameraHealth {
            camera_id: cam.model().id(),
            status,
            observations,
            exposure_offset_nanos: offset.clamp(i32::MIN as i64, i32::MAX as i64) as i32,
        });
    }
    let markers = truth.markers_world_mm;
    for (i, m) in markers.iter().enumerate() {
        let mut mask = 0u8;
        for cam in &rig.cameras {
            if cam.truth().drawn[i] {
                mask |= 1 << cam.model().id();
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
    rig.motion().sample(pulse_nanos, &mut pose);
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

fn percentile_ms(window: &[u64], p: f64) -> f64 {
    if window.is_empty() {
        return f64::NAN;
    }
    let mut v = window.to_vec();
    v.sort_unstable();
    v[((v.len() - 1) as f64 * p).round() as usize] as f64 / 1e6
}

pub fn run(args: &RunArgs) -> Result<(), AppError> {
    if !(args.status_interval_secs.is_finite() && args.status_interval_secs > 0.0) {
        return Err(AppError::Config(
            "--status-interval-secs must be a positive number".into(),
        ));
    }
    let udp = parse_addr("--udp", &args.udp)?;
    let http = parse_addr("--http", &args.http)?;
    let discovery = parse_addr("--discovery", &args.discovery)?;
    let osc = parse_addr("--osc", &args.osc)?;
    let cfg = load_rig(args)?;
    eprintln!(
        "democap: no D415 support in this build yet (the devices issue adds it); running the \
         simulated rig: {} cameras at {} Hz, seed {}",
        cfg.cameras.len(),
        cfg.frame_rate_hz,
        cfg.seed
    );
    let shared = Arc::new(Shared::default());
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone())
            .map_err(|e| AppError::Internal(format!("cannot install signal handler: {e}")))?;
    }
    let config_json = serde_json::json!({
        "source": "simulated rig",
        "frame_rate_hz": cfg.frame_rate_hz,
        "seed": cfg.seed,
        "cameras": cfg.cameras.iter().map(|c| serde_json::json!({"id": c.id, "name": c.name, "position_mm": c.position_mm})).collect::<Vec<_>>(),
        "udp": args.udp,
        "http": args.http,
        "discovery": args.discovery,
        "record_dir": args.record_dir,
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
    let mut sender = match udp {
        Some(dest) => {
            eprintln!("democap: streaming pose frames to {dest}");
            Some(PoseSender::new(dest, args.multicast_ttl).map_err(AppError::Config)?)
        }
        None => None,
    };
    let mut osc_out = match osc {
        Some(dest) => {
            eprintln!("democap: sending OSC joints to {dest}");
            Some((
                PoseSender::new(dest, args.multicast_ttl).map_err(AppError::Config)?,
                [0u8; MAX_OSC_BYTES],
            ))
        }
        None => None,
    };
    let seed = cfg.seed;
    let frame_rate_hz = cfg.frame_rate_hz;
    let mut rig = SimRig::new(cfg, Arc::new(ProceduralWalk::new(seed)))
        .map_err(|e| AppError::Config(e.to_string()))?;
    let mut models = rig.camera_models();
    let mut calibration_summary = "simulated rig (exact poses)".to_string();
    let mut calibration_grades = Vec::new();
    if let Some(path) = &args.calibration {
        let text = std::fs::read_to_string(path)
            .map_err(|e| AppError::Input(format!("{}: {e}", path.display())))?;
        let file = CalibrationFile::from_toml(&text)
            .map_err(|e| AppError::Config(format!("{}: {e}", path.display())))?;
        let serials: Vec<(u8, String)> = models
            .iter()
            .map(|m| (m.id(), format!("SIM-{}", m.id())))
            .collect();
        let connected: Vec<(u8, &str)> = serials.iter().map(|(i, s)| (*i, s.as_str())).collect();
        file.check_serials(&connected)
            .map_err(|e| AppError::Config(format!("{}: {e}", path.display())))?;
        for m in models.iter_mut() {
            if let Some(entry) = file.camera.iter().find(|c| c.id == m.id()) {
                *m = entry.model().map_err(|e| {
                    AppError::Config(format!("{}: camera {}: {e}", path.display(), m.id()))
                })?;
            }
        }
        calibration_grades = file
            .camera
            .iter()
            .map(|c| {
                format!(
                    "camera {}: grade {} ({:.2} px)",
                    c.id, c.grade, c.residual_px
                )
            })
            .collect();
        calibration_summary = format!("{} (made {})", path.display(), file.date);
        eprintln!("democap: using calibration {calibration_summary}");
    }
    let mut bump = BumpMonitor::new(models.clone());
    let mut grouper = FrameGrouper::new(frame_rate_hz);
    let mut sync_misses = vec![0u64; models.len()];
    let mut bump_said: Vec<String> = Vec::new();
    let names: Vec<String> = rig.cameras.iter().map(|c| c.name().to_string()).collect();
    let mut pipe = Box::new(CloudPipeline::new(PipelineConfig::default(), rig.volume));
    let clock = MonotonicClock;
    let start = clock.now_nanos();
    let wall = Instant::now();
    let period = Duration::from_secs_f64(1.0 / frame_rate_hz as f64);
    let interval = Duration::from_secs_f64(args.status_interval_secs);
    let mut next_status = wall + interval;
    let mut last_status = wall;
    let mut acc = Interval {
        errors_mm: Vec::with_capacity(MARKER_COUNT * 1024),
        ..Interval::default()
    };
    let mut latencies = Vec::with_capacity(LATENCY_WINDOW);
    let mut latency_next = 0usize;
    let mut camera_failures = vec![0u64; models.len()];
    let mut frame = PoseFrame::new(0);
    let mut datagram = [0u8; democap_core::wire::MAX_DATAGRAM_BYTES];
    let mut recorder: Option<Recorder> = None;
    let mut recorded_total = 0u64;
    let mut total = 0u64;
    while !stop.load(Ordering::Relaxed) && args.frames.is_none_or(|n| total < n) {
        if !args.fast {
            let deadline = wall + period.mul_f64(total as f64);
            if let Some(wait) = deadline.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        // Recording on/off as the control endpoint asked.
        let want = shared.recording_requested.load(Ordering::Relaxed);
        if want && recorder.is_none() {
            let unix = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            match Recorder::start(&args.record_dir, unix) {
                Ok(r) => {
                    eprintln!("democap: recording to {}", r.path.display());
                    recorder = Some(r);
                }
                Err(e) => {
                    eprintln!("democap: cannot record: {e}");
                    shared.recording_requested.store(false, Ordering::Relaxed);
                }
            }
        } else if !want {
            if let Some(r) = recorder.take() {
                let path = r.path.clone();
                match r.stop() {
                    Ok(n) => {
                        recorded_total += n;
                        eprintln!("democap: recorded {n} frames to {}", path.display());
                    }
                    Err(e) => eprintln!("democap: recording failed: {e}"),
                }
            }
        }
        let trigger_nanos = clock.now_nanos();
        let pulse = rig
            .trigger
            .fire()
            .map_err(|e| AppError::Internal(format!("trigger: {e}")))?;
        grouper.pulse(pulse);
        let t0 = Instant::now();
        for (slot, cam) in rig.cameras.iter_mut().enumerate() {
            if let Err(e) = cam.render_latest() {
                eprintln!("democap: camera {}: {e}", cam.model().id());
                continue;
            }
            // Which pulse the camera's own clock says this frame belongs to.
            if let Ok(f) = cam.frame() {
                let assigned = grouper.assign(slot, &f.meta);
                if !matches!(assigned, Assignment::Pulse { index, .. } if index == pulse.index) {
                    sync_misses[slot] += 1;
                }
            }
        }
        let frames_nanos = clock.now_nanos();
        let t1 = Instant::now();
        let stats = pipe.capture_and_process(&mut rig.cameras, &models);
        let solved_nanos = clock.now_nanos();
        bump.add(pipe.observations().as_slice());
        let said = bump.messages();
        if said != bump_said {
            for m in said.iter().filter(|m| !bump_said.contains(m)) {
                eprintln!("democap: {m}");
            }
            bump_said = said;
        }
        let t2 = Instant::now();
        truth_frame(&rig, &stats, total as u32, &mut frame);
        let mut flags = FLAG_SIMULATED | FLAG_SIMULATED_TRUTH;
        if stats
            .cameras
            .iter()
            .take(models.len())
            .any(|c| !matches!(c, CameraOutcome::Detected(_)))
        {
            flags |= FLAG_INCOMPLETE;
        }
        frame.stamps.trigger_nanos = trigger_nanos;
        frame.stamps.last_frame_offset_nanos = (frames_nanos - trigger_nanos) as u32;
        frame.stamps.solved_offset_nanos = (solved_nanos - trigger_nanos) as u32;
        let sent_nanos = clock.now_nanos();
        frame.stamps.sent_offset_nanos = (sent_nanos - trigger_nanos) as u32;
        match encode_frame(flags, &frame, &mut datagram) {
            Ok(bytes) => {
                if let Some(s) = sender.as_mut() {
                    s.send(bytes);
                }
                if let Some(r) = recorder.as_mut() {
                    r.record(bytes);
                }
            }
            Err(e) => eprintln!("democap: frame {total}: {e}"),
        }
        if let Some((out, buf)) = osc_out.as_mut() {
            let unix_nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .ok();
            if let Ok(bytes) = osc::encode_joints(&frame, osc::ntp_time_tag(unix_nanos), buf) {
                out.send(bytes);
            }
        }
        let latency = sent_nanos - trigger_nanos;
        if latencies.len() < LATENCY_WINDOW {
            latencies.push(latency);
        } else {
            latencies[latency_next] = latency;
            latency_next = (latency_next + 1) % LATENCY_WINDOW;
        }
        let m = match_cloud(
            &rig.cameras[0].truth().markers_world_mm,
            &rig.observable(),
            pipe.cloud().points(),
            RECOVERY_GATE_MM,
        );
        acc.frames += 1;
        acc.observations += pipe.observations().len() as u64;
        acc.cloud_points += pipe.cloud().len() as u64;
        acc.observable += m.observable as u64;
        acc.recovered += m.recovered as u64;
        acc.errors_mm.extend(m.error_mm.iter().flatten());
        for (slot, c) in stats.cameras.iter().take(models.len()).enumerate() {
            match c {
                CameraOutcome::Detected(s) => {
                    acc.per_camera_observations[slot] += s.observations as u64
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
        total += 1;
        let now = Instant::now();
        let last_frame = args.frames == Some(total);
        if now >= next_status || last_frame {
            let elapsed = (clock.now_nanos() - start) as f64 / 1e9;
            let span = (now - last_status).as_secs_f64().max(1e-9);
            let p50 = percentile_ms(&latencies, 0.5);
            let p99 = percentile_ms(&latencies, 0.99);
            println!("{}", acc.line(elapsed, span, models.len(), (p50, p99)));
            // Publish without ever waiting for an HTTP client.
            if let Ok(mut s) = shared.status.try_lock() {
                *s = Status {
                    name: "democap".into(),
                    version: env!("CARGO_PKG_VERSION").into(),
                    source: "simulated rig (pose = simulator truth)".into(),
                    running_secs: elapsed,
                    frames: total,
                    fps: acc.frames as f64 / span,
                    latency_ms_p50: p50,
                    latency_ms_p99: p99,
                    latency_ms_max: latencies.iter().max().copied().unwrap_or(0) as f64 / 1e6,
                    send_errors: sender.as_ref().map_or(0, |s| s.errors),
                    recorder_drops: recorder.as_ref().map_or(0, |r| r.drops),
                    cameras: (0..models.len())
                        .map(|slot| CameraStatus {
                            id: models[slot].id(),
                            name: names[slot].clone(),
                            state: camera_state(&stats.cameras[slot]).1.into(),
                            observations_per_frame: acc.per_camera_observations[slot] as f64
                                / acc.frames.max(1) as f64,
                            failures: camera_failures[slot],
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
                        .collect::<Vec<_>>()
                        .join("; "),
                    calibration: calibration_summary.clone(),
                    calibration_grades: calibration_grades.clone(),
                    bumps: bump_said.clone(),
                    recording: recorder.as_ref().map(|r| r.path.display().to_string()),
                    recorded_frames: recorded_total + recorder.as_ref().map_or(0, |r| r.queued),
                };
            }
            let errors = std::mem::take(&mut acc.errors_mm);
            acc = Interval {
                errors_mm: errors,
                ..Interval::default()
            };
            acc.errors_mm.clear();
            last_status = now;
            next_status = now + interval;
        }
    }
    if let Some(r) = recorder.take() {
        let path = r.path.clone();
        match r.stop() {
            Ok(n) => eprintln!("democap: recorded {n} frames to {}", path.display()),
            Err(e) => eprintln!("democap: recording failed: {e}"),
        }
    }
    shared.stop.store(true, Ordering::Relaxed);
    eprintln!(
        "democap: stopped after {total} frame sets{}",
        if stop.load(Ordering::Relaxed) {
            " (signal)"
        } else {
            ""
        }
    );
    Ok(())
}
