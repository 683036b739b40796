//! `democap selftest`: streams every camera for a few seconds through the capture threads,
//! the trigger and the frame grouper, detects markers in each frame, and reports per camera
//! the frame rate, how many frames matched their trigger pulse, the sync state and clock
//! drift, and the markers seen; then says pass or fail, and why.
//!
//! On a box it brings up the D415s on the bus (`board::bringup`) and pulses the board
//! profile's trigger line; `--sim` runs the same checks on the simulated rig, so they are
//! tested where there is no camera. With no camera and no `--sim` it says so and exits 69
//! (EX_UNAVAILABLE): a self-test that tested nothing has not passed.

use std::time::{Duration, Instant};

use democap_board::bringup::{Mode, bring_up};
use democap_board::d415::Device;
use democap_board::profile::BoardProfile;
use democap_board::v4l2::controls::MarkerSettings;
use democap_core::detect::{DetectScratch, DetectorConfig, Observations, detect_markers};
use democap_core::frame::{CameraModel, CaptureVolume, DepthFrame, IrFrame};
use democap_core::ports::{CameraSource, Trigger};
use democap_core::sync::{Assignment, FrameGrouper, SyncState};
use democap_sim::{ProceduralWalk, RigConfig, SimRig};

use crate::AppError;
use crate::capture::{Camera, CameraThreads, Collected, Fault};

#[derive(clap::Args, Debug, Clone)]
pub struct SelftestArgs {
    /// Seconds to stream.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Test the simulated rig instead of the cameras on the bus.
    #[arg(long)]
    pub sim: bool,
    /// Simulated faults, as `democap run --sim-fault` (with --sim).
    #[arg(long)]
    pub sim_fault: Vec<String>,
    /// Board profile for the trigger line (rpi5, jetson-orin-nano, rock5b).
    #[arg(long, default_value = "rpi5")]
    pub profile: String,
    #[arg(long, default_value_t = 848)]
    pub width: u16,
    #[arg(long, default_value_t = 480)]
    pub height: u16,
    #[arg(long, default_value_t = 90)]
    pub fps: u32,
    /// Manual exposure for the markers, microseconds.
    #[arg(long, default_value_t = 1000)]
    pub exposure_micros: u32,
    #[arg(long, default_value_t = 150)]
    pub laser_power_mw: u16,
    #[arg(long, default_value_t = 16)]
    pub gain: i32,
    /// How long a frame set waits for its cameras (default: 90 % of the frame period). The
    /// simulated cameras render their images on the CPU: on a loaded machine give them more.
    #[arg(long)]
    pub set_deadline_ms: Option<f64>,
}

impl Default for SelftestArgs {
    fn default() -> Self {
        Self {
            seconds: 5.0,
            sim: false,
            sim_fault: Vec::new(),
            profile: "rpi5".into(),
            width: 848,
            height: 480,
            fps: 90,
            exposure_micros: 1000,
            laser_power_mw: 150,
            gain: 16,
            set_deadline_ms: None,
        }
    }
}

/// One camera's result.
#[derive(Clone, Debug, Default)]
pub struct CameraReport {
    pub name: String,
    pub frames: u64,
    pub fps: f64,
    /// Frames that matched the pulse of the set being assembled.
    pub on_pulse: u64,
    pub sync: String,
    pub drift_ppm: f64,
    pub markers_per_frame: f64,
    pub errors: u64,
    pub losses: u64,
    /// Why it failed (empty: passed).
    pub problems: Vec<String>,
    /// Worth a look, not a failure (no markers in view).
    pub warnings: Vec<String>,
}

/// The whole result.
#[derive(Clone, Debug, Default)]
pub struct SelftestReport {
    pub source: String,
    pub trigger: String,
    pub pulses: u64,
    pub seconds: f64,
    pub cameras: Vec<CameraReport>,
    /// About the run as a whole, not a failure (the trigger fell behind its rate).
    pub notes: Vec<String>,
}

impl SelftestReport {
    pub fn passed(&self) -> bool {
        !self.cameras.is_empty() && self.cameras.iter().all(|c| c.problems.is_empty())
    }

    pub fn lines(&self) -> Vec<String> {
        let mut out = vec![format!(
            "selftest: {} for {:.1} s, trigger {}, {} pulses",
            self.source, self.seconds, self.trigger, self.pulses
        )];
        out.extend(self.notes.iter().map(|n| format!("selftest: note: {n}")));
        for (i, c) in self.cameras.iter().enumerate() {
            out.push(format!(
                "camera {i} ({}): {:.1} fps, {} frames, {} on their pulse ({:.0} %), sync {} \
                 (drift {:+.1} ppm), {:.1} markers per frame, {} errors, {} losses: {}",
                c.name,
                c.fps,
                c.frames,
                c.on_pulse,
                100.0 * c.on_pulse as f64 / self.pulses.max(1) as f64,
                c.sync,
                c.drift_ppm,
                c.markers_per_frame,
                c.errors,
                c.losses,
                if c.problems.is_empty() {
                    "ok".to_string()
                } else {
                    format!("FAIL ({})", c.problems.join("; "))
                },
            ));
            for w in &c.warnings {
                out.push(format!("camera {i} ({}): note: {w}", c.name));
            }
        }
        out.push(format!(
            "selftest: {}",
            if self.passed() { "passed" } else { "FAILED" }
        ));
        out
    }
}

pub fn selftest(args: &SelftestArgs) -> Result<(), AppError> {
    let report = selftest_report(args)?;
    for l in report.lines() {
        println!("{l}");
    }
    if report.passed() {
        Ok(())
    } else {
        Err(AppError::Failed("selftest failed (see above)".into()))
    }
}

pub fn selftest_report(args: &SelftestArgs) -> Result<SelftestReport, AppError> {
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 600.0) {
        return Err(AppError::Config(format!(
            "--seconds {}: give 0 to 600 seconds",
            args.seconds
        )));
    }
    if let Some(ms) = args.set_deadline_ms
        && !(ms.is_finite() && ms > 0.0 && ms <= 10_000.0)
    {
        return Err(AppError::Config(format!(
            "--set-deadline-ms {ms}: must be above 0 and at most 10000"
        )));
    }
    let faults = args
        .sim_fault
        .iter()
        .map(|f| Fault::parse(f))
        .collect::<Result<Vec<_>, _>>()?;
    if args.sim {
        return sim(args, &faults);
    }
    if !faults.is_empty() {
        return Err(AppError::Config("--sim-fault needs --sim".into()));
    }
    real(args)
}

fn sim(args: &SelftestArgs, faults: &[Fault]) -> Result<SelftestReport, AppError> {
    let cfg =
        RigConfig::default_rig().map_err(|e| AppError::Internal(format!("built-in rig: {e}")))?;
    let seed = cfg.seed;
    let mut rig = SimRig::new(cfg, std::sync::Arc::new(ProceduralWalk::new(seed)))
        .map_err(|e| AppError::Config(e.to_string()))?;
    let models = rig.camera_models();
    let names = rig.cameras.iter().map(|c| c.name().to_string()).collect();
    let volume = rig.volume;
    let cameras = std::mem::take(&mut rig.cameras);
    let trigger = format!("simulated, {} Hz", rig.trigger.frame_rate_hz());
    stream(
        "simulated rig".into(),
        trigger,
        cameras,
        names,
        models,
        volume,
        &mut rig.trigger,
        true,
        args.seconds,
        args.set_deadline_ms,
        faults,
    )
}

fn real(args: &SelftestArgs) -> Result<SelftestReport, AppError> {
    let mode = Mode {
        width: args.width,
        height: args.height,
        fps: args.fps,
    };
    mode.validate().map_err(AppError::Config)?;
    let profile = BoardProfile::builtin(&args.profile).map_err(AppError::Config)?;
    let sysfs = democap_board::usb::sysfs_root();
    let on_bus = democap_board::usb::enumerate(&sysfs);
    if on_bus.is_empty() {
        return Err(AppError::Unavailable(format!(
            "no D415 found (looked for USB 8086:0ad3 under {}): the selftest needs cameras; \
             `democap selftest --sim` runs it on the simulated rig",
            sysfs.display()
        )));
    }
    let settings = MarkerSettings {
        exposure_micros: args.exposure_micros,
        laser_power_mw: args.laser_power_mw,
        gain: args.gain,
    };
    let mut cameras = Vec::new();
    let mut names = Vec::new();
    let mut failed = Vec::new();
    for (i, usb) in on_bus.iter().enumerate() {
        let mut device = Device::arrived(&usb.port_path);
        match bring_up(i as u8, usb, &mut device, mode, &settings) {
            Ok(s) => {
                eprintln!(
                    "democap: camera {i} at {} (serial {}): {} over {}",
                    usb.port_path,
                    usb.serial,
                    device.log.last().map_or("", String::as_str),
                    s.transport
                );
                names.push(format!("{} {}", usb.port_path, usb.serial));
                cameras.push(s.camera);
            }
            Err(e) => failed.push(CameraReport {
                name: format!("{} {}", usb.port_path, usb.serial),
                problems: vec![e],
                ..CameraReport::default()
            }),
        }
    }
    // Detection in each camera's own frame: no extrinsics are needed to see markers.
    let models: Vec<CameraModel> = cameras
        .iter()
        .map(|c| CameraModel::new(c.camera_id(), c.intrinsics(), glam::Affine3A::IDENTITY))
        .collect::<Result<_, _>>()
        .map_err(|e| AppError::Internal(format!("camera model: {e:?}")))?;
    let volume = CaptureVolume::new(
        glam::Vec3::new(-20_000.0, -20_000.0, 100.0),
        glam::Vec3::new(20_000.0, 20_000.0, 20_000.0),
    )
    .map_err(|e| AppError::Internal(format!("volume: {e:?}")))?;
    let chip = democap_board::gpio::find_chip(&profile.gpiochip_label);
    // The loop-back line, where the profile has one: the trigger's edge jitter.
    let loopback = match (&chip, profile.loopback_line) {
        (Ok(chip), Some(line)) => Some(
            democap_board::gpio::LoopbackMonitor::start(chip, line, mode.fps as f32)
                .map_err(|e| e.to_string()),
        ),
        _ => None,
    };
    let trigger = chip.and_then(|chip| {
        democap_board::gpio::GpioTrigger::new(&chip, profile.trigger_line, mode.fps as f32)
    });
    let mut report = match trigger {
        Ok(mut t) => stream(
            "D415s on the bus".into(),
            format!(
                "GPIO {}:{} at {} Hz",
                profile.gpiochip_label, profile.trigger_line, mode.fps
            ),
            cameras,
            names,
            models,
            volume,
            &mut t,
            false,
            args.seconds,
            args.set_deadline_ms,
            &[],
        )?,
        Err(e) => {
            // Without the trigger line the cameras are not synchronised: that is a failure.
            let mut r = SelftestReport {
                source: "D415s on the bus".into(),
                trigger: format!("unavailable ({e})"),
                seconds: args.seconds,
                ..SelftestReport::default()
            };
            for n in names {
                r.cameras.push(CameraReport {
                    name: n,
                    problems: vec![format!("no trigger: {e}")],
                    ..CameraReport::default()
                });
            }
            r
        }
    };
    match loopback {
        Some(Ok(m)) => {
            let j = m.jitter();
            report.trigger = format!("{}; loop-back line {}: {j}", report.trigger, m.line);
            if j.edges == 0 && report.pulses > 0 {
                report
                    .trigger
                    .push_str(" (no edge seen: is the loop-back wired to the trigger output?)");
            }
        }
        Some(Err(e)) => report.trigger = format!("{}; loop-back unavailable: {e}", report.trigger),
        None => {}
    }
    report.cameras.extend(failed);
    Ok(report)
}

/// Streams `cameras` for `seconds`, one frame set per trigger pulse, and judges each.
#[allow(clippy::too_many_arguments)]
fn stream<C: Camera, T: Trigger>(
    source: String,
    trigger_name: String,
    cameras: Vec<C>,
    names: Vec<String>,
    models: Vec<CameraModel>,
    volume: CaptureVolume,
    trigger: &mut T,
    pace: bool,
    seconds: f64,
    set_deadline_ms: Option<f64>,
    faults: &[Fault],
) -> Result<SelftestReport, AppError> {
    let rate = trigger.frame_rate_hz();
    let period = Duration::from_secs_f64(1.0 / f64::from(rate));
    let n = cameras.len();
    let set_deadline =
        set_deadline_ms.map_or(period.mul_f64(0.9), |ms| Duration::from_secs_f64(ms / 1e3));
    let (cams, _rejoin) = CameraThreads::start(cameras, faults, u64::MAX)?;
    let mut grouper = FrameGrouper::new(rate);
    let config = DetectorConfig::default();
    let mut scratch = Box::new(DetectScratch::new());
    let mut observations = Box::new(Observations::new());
    let mut on_pulse = vec![0u64; n];
    let mut markers = vec![0u64; n];
    let mut detected_frames = vec![0u64; n];
    let mut late = vec![0u64; n];
    let start = Instant::now();
    let mut pulses = 0u64;
    while start.elapsed().as_secs_f64() < seconds {
        if pace {
            let due = start + period.mul_f64(pulses as f64);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        let pulse = trigger
            .fire()
            .map_err(|e| AppError::Internal(format!("trigger: {e}")))?;
        pulses += 1;
        grouper.pulse(pulse);
        let deadline = Instant::now() + set_deadline;
        for slot in 0..n {
            let g = &mut grouper;
            let got = cams.collect(
                slot,
                deadline,
                |meta| {
                    matches!(g.assign(slot, meta), Assignment::Pulse { index, .. } if index == pulse.index)
                },
                &mut late[slot],
            );
            if let Collected::Frame(buf) = got {
                on_pulse[slot] += 1;
                let size = models[slot].intrinsics().size;
                observations.clear(); // detection appends
                if let (Ok(ir), Ok(depth)) = (
                    IrFrame::new(size, buf.ir_pixels()),
                    DepthFrame::new(size, buf.depth_units_mm, buf.depth_pixels()),
                ) && detect_markers(
                    &ir,
                    &depth,
                    &models[slot],
                    &volume,
                    &config,
                    &mut scratch,
                    &mut observations,
                )
                .is_ok()
                {
                    markers[slot] += observations.len() as u64;
                    detected_frames[slot] += 1;
                }
                cams.release(slot, buf);
            }
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    let mut report = SelftestReport {
        source,
        trigger: trigger_name,
        pulses,
        seconds: elapsed,
        cameras: Vec::new(),
        notes: Vec::new(),
    };
    // The loop fires each pulse after the last set's detection: where that takes longer than
    // a frame period (the simulated cameras render on this CPU too), the trigger itself runs
    // slow. That is the box's doing, not a camera's: each camera is judged against the
    // pulses that were fired.
    let pulse_hz = pulses as f64 / elapsed.max(1e-9);
    if pulse_hz < 0.9 * f64::from(rate) {
        report.notes.push(format!(
            "the trigger fired {pulses} pulses in {elapsed:.2} s ({pulse_hz:.1} Hz, under 90 % \
             of {rate} Hz): each pulse waits for the last set's frames and their detection, \
             and this machine did not keep up; each camera is judged against the pulses fired"
        ));
    }
    for slot in 0..n {
        let counters = &cams.counters[slot];
        let frames = counters
            .delivered
            .load(std::sync::atomic::Ordering::Relaxed);
        let health = grouper.health(slot);
        let mut c = CameraReport {
            name: names.get(slot).cloned().unwrap_or_default(),
            frames,
            fps: frames as f64 / elapsed.max(1e-9),
            on_pulse: on_pulse[slot],
            sync: health.map_or("unknown".into(), |h| {
                format!("{:?}", h.state).to_lowercase()
            }),
            drift_ppm: health.map_or(0.0, |h| h.drift_ppm),
            markers_per_frame: markers[slot] as f64 / detected_frames[slot].max(1) as f64,
            errors: counters.errors.load(std::sync::atomic::Ordering::Relaxed),
            losses: counters.losses.load(std::sync::atomic::Ordering::Relaxed),
            ..CameraReport::default()
        };
        if (c.frames as f64) < 0.9 * pulses as f64 {
            c.problems.push(format!(
                "{} frames for {pulses} trigger pulses ({:.1} fps against {pulse_hz:.1} Hz \
                 fired): under 90 % of its trigger",
                c.frames, c.fps
            ));
        }
        if (c.on_pulse as f64) < 0.9 * pulses as f64 {
            c.problems.push(format!(
                "only {} of {pulses} frames matched their trigger pulse (free-running, or \
                 the sync cable?)",
                c.on_pulse
            ));
        }
        if health.is_some_and(|h| h.state != SyncState::Synced) {
            c.problems
                .push(format!("not in sync at the end ({})", c.sync));
        }
        if c.losses > 0 {
            c.problems.push(format!(
                "lost {} time(s): {}",
                c.losses,
                counters.loss_reason()
            ));
        }
        if c.errors > 0 {
            c.problems.push(format!("{} frame errors", c.errors));
        }
        if markers[slot] == 0 {
            c.warnings
                .push("no markers seen: is the suit (or a marker) in view?".into());
        }
        report.cameras.push(c);
    }
    Ok(report)
}
