//! `democap calibrate`: the guided wand wave and floor step over the live stream (today the
//! simulated rig's point-level path), then the solve, the graded report, and the calibration
//! file, or a refusal that says what is wrong and what to do.

use std::path::PathBuf;

use democap_calib::file::CalibrationFile;
use democap_calib::objects::{DEFAULT_OBJECTS_TOML, Objects, detections};
use democap_calib::solve::{CameraInfo, Collector, solve};
use democap_core::detect::Observations;
use democap_sim::RigConfig;
use democap_sim::points::PointSim;
use democap_sim::props::{WandMotion, lframe_markers, nobody};
use glam::Vec3;

use crate::AppError;

#[derive(clap::Args, Debug, Clone)]
pub struct CalibrateArgs {
    /// Where to write the calibration.
    #[arg(long, default_value = "calibration.toml")]
    pub out: PathBuf,
    /// Calibration objects (TOML: wand spacings, L-frame arms); the shipped ones if not given.
    #[arg(long)]
    pub objects: Option<PathBuf>,
    /// Rig description of the simulated rig.
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Give up after this many seconds of waving.
    #[arg(long, default_value_t = 120.0)]
    pub max_wave_secs: f64,
    /// Seed of the simulated wave.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

fn read(path: &PathBuf) -> Result<String, AppError> {
    std::fs::read_to_string(path).map_err(|e| AppError::Input(format!("{}: {e}", path.display())))
}

pub fn calibrate(args: &CalibrateArgs) -> Result<(), AppError> {
    let objects = match &args.objects {
        Some(p) => Objects::from_toml(&read(p)?)
            .map_err(|e| AppError::Config(format!("{}: {e}", p.display())))?,
        None => Objects::from_toml(DEFAULT_OBJECTS_TOML)
            .map_err(|e| AppError::Internal(e.to_string()))?,
    };
    let rig = match &args.rig {
        Some(p) => RigConfig::from_toml(&read(p)?)
            .map_err(|e| AppError::Config(format!("{}: {e}", p.display())))?,
        None => RigConfig::default_rig().map_err(|e| AppError::Internal(e.to_string()))?,
    };
    eprintln!(
        "democap calibrate: simulated rig ({} cameras); wave the wand ({} + {} mm) through the \
         whole volume",
        rig.cameras.len(),
        objects.wand.a_to_middle_mm,
        objects.wand.middle_to_b_mm
    );
    let mut sim = PointSim::new(&rig, args.seed).map_err(|e| AppError::Config(e.to_string()))?;
    let models: Vec<_> = sim.camera_models().copied().collect();
    let infos: Vec<CameraInfo> = models
        .iter()
        .map(|m| CameraInfo {
            id: m.id(),
            serial: format!("SIM-{}", m.id()),
            intrinsics: *m.intrinsics(),
        })
        .collect();
    let mut collector = Collector::new(infos, objects);
    let wand = WandMotion::new(
        objects.wand.a_to_middle_mm as f32,
        objects.wand.middle_to_b_mm as f32,
        args.seed,
    );
    let body = nobody();
    let mut obs = Observations::new();
    let rate = rig.frame_rate_hz as f64;
    let max_frames = (args.max_wave_secs * rate) as usize;
    let per_camera = |sim: &PointSim, obs: &Observations| -> Vec<_> {
        sim.camera_models()
            .map(|m| detections(obs.as_slice(), m.id(), m.intrinsics()))
            .collect()
    };
    let mut frame = 0usize;
    while frame < max_frames {
        obs.clear();
        sim.observe_markers(
            &body,
            &wand.markers((frame as f64 / rate) as f32),
            0xff,
            &mut obs,
        );
        collector.add_frame(&per_camera(&sim, &obs));
        frame += 1;
        if frame.is_multiple_of((rate as usize).max(1)) {
            let advice: Vec<String> = collector
                .progress()
                .into_iter()
                .filter_map(|p| p.advice)
                .collect();
            if advice.is_empty() {
                break;
            }
            eprintln!("  {:>4.0} s: {}", frame as f64 / rate, advice.join("; "));
        }
    }
    if collector.several_wands > 0 {
        eprintln!(
            "  {} frames showed two wands and were ignored: keep one wand in view",
            collector.several_wands
        );
    }
    eprintln!(
        "democap calibrate: {} wand samples in {:.0} s; now lay the L-frame on the floor",
        collector.samples.len(),
        frame as f64 / rate
    );
    let l = objects.lframe;
    let lframe = lframe_markers(
        Vec3::ZERO,
        0.0,
        l.x_arm_mm as f32,
        l.z_arm_mm as f32,
        l.marker_radius_mm as f32,
    );
    let floor: Vec<_> = (0..rate as usize)
        .map(|_| {
            obs.clear();
            sim.observe_markers(&body, &lframe, 0xff, &mut obs);
            per_camera(&sim, &obs)
        })
        .collect();
    let solution = solve(&collector, &floor).map_err(|e| AppError::Data(e.to_string()))?;
    println!(
        "| camera | serial | grade | reprojection (px) | ray residual (mm) | samples | image cells |"
    );
    println!("|---|---|---|---:|---:|---:|---:|");
    for c in &solution.cameras {
        println!(
            "| {} | {} | {} | {:.3} | {:.2} | {} | {}/9 |",
            c.id,
            c.serial,
            c.grade(),
            c.residual_px,
            c.residual_mm,
            c.samples,
            c.covered_cells
        );
    }
    println!(
        "wand length RMS error {:.2} mm",
        solution.wand_length_rms_mm
    );
    let date = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let file = CalibrationFile::from_solution(&solution, &format!("unix:{date}"));
    let text = file
        .to_toml()
        .map_err(|e| AppError::Internal(e.to_string()))?;
    std::fs::write(&args.out, text)
        .map_err(|e| AppError::Input(format!("cannot write {}: {e}", args.out.display())))?;
    eprintln!("democap calibrate: wrote {}", args.out.display());
    Ok(())
}
