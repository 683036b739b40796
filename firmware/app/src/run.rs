//! `democap run`: trigger -> cameras -> detection -> fusion -> T_N -> views, with a status
//! line every interval. The model, pose solving and UDP output join this loop with the
//! hot-loop and Ethernet issues.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use democap_board::MonotonicClock;
use democap_core::body::MARKER_COUNT;
use democap_core::pipeline::{CameraOutcome, CloudPipeline, PipelineConfig};
use democap_core::ports::{Clock, Trigger};
use democap_sim::eval::match_cloud;
use democap_sim::{NoiseConfig, ProceduralWalk, RigConfig, SimRig};

use crate::{AppError, RunArgs};

/// Gate for counting a true marker as recovered in the status line, mm.
const RECOVERY_GATE_MM: f32 = 100.0;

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
}

impl Interval {
    fn line(&mut self, elapsed_secs: f64, interval_secs: f64, cameras: usize) -> String {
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
             err_p50={p50:.1}mm sim={:.2}ms pipeline={:.2}ms (max {:.2}) failed_cams={} empty={}",
            self.frames as f64 / interval_secs,
            self.observations as f64 / f / cameras.max(1) as f64,
            self.cloud_points as f64 / f,
            self.sim_nanos as f64 / f / 1e6,
            self.pipeline_nanos as f64 / f / 1e6,
            self.pipeline_max_nanos as f64 / 1e6,
            self.camera_failures,
            self.empty,
        )
    }
}

pub fn run(args: &RunArgs) -> Result<(), AppError> {
    if !(args.status_interval_secs.is_finite() && args.status_interval_secs > 0.0) {
        return Err(AppError::Config(
            "--status-interval-secs must be a positive number".into(),
        ));
    }
    let cfg = load_rig(args)?;
    eprintln!(
        "democap: no D415 support in this build yet (the devices issue adds it); running the \
         simulated rig: {} cameras at {} Hz, seed {}",
        cfg.cameras.len(),
        cfg.frame_rate_hz,
        cfg.seed
    );
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone())
            .map_err(|e| AppError::Internal(format!("cannot install signal handler: {e}")))?;
    }
    let seed = cfg.seed;
    let frame_rate_hz = cfg.frame_rate_hz;
    let mut rig = SimRig::new(cfg, Arc::new(ProceduralWalk::new(seed)))
        .map_err(|e| AppError::Config(e.to_string()))?;
    let models = rig.camera_models();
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
    let mut total = 0u64;
    while !stop.load(Ordering::Relaxed) && args.frames.is_none_or(|n| total < n) {
        if !args.fast {
            let deadline = wall + period.mul_f64(total as f64);
            if let Some(wait) = deadline.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        rig.trigger
            .fire()
            .map_err(|e| AppError::Internal(format!("trigger: {e}")))?;
        let t0 = Instant::now();
        for cam in rig.cameras.iter_mut() {
            if let Err(e) = cam.render_latest() {
                eprintln!("democap: camera {}: {e}", cam.model().id());
            }
        }
        let t1 = Instant::now();
        let stats = pipe.capture_and_process(&mut rig.cameras, &models);
        let t2 = Instant::now();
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
        acc.camera_failures += stats
            .cameras
            .iter()
            .take(models.len())
            .filter(|c| !matches!(c, CameraOutcome::Detected(_)))
            .count() as u64;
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
            println!("{}", acc.line(elapsed, span, models.len()));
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
