//! Renders one frame set of the simulated rig and writes what each camera sees (IR, depth)
//! and the two views the model gets, as PNG files.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use clap::Parser;
use democap_core::pipeline::{CloudPipeline, PipelineConfig};
use democap_core::ports::Trigger;
use democap_core::render::{VIEW_SIZE, View};
use democap_sim::{NoiseConfig, ProceduralWalk, RigConfig, SimRig};
use democap_tools::snapshot::{depth_to_grey, unit_to_grey, write_grey_png};

/// Picture the simulated rig.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// Output folder.
    #[arg(long, default_value = "snapshot")]
    out: PathBuf,
    /// Frame set to capture (at the rig's frame rate).
    #[arg(long, default_value_t = 15)]
    frame: u64,
    /// Turn every noise source off.
    #[arg(long)]
    no_noise: bool,
    /// Seed for the rig and the motion.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

fn run(args: &Args) -> Result<(), String> {
    let mut cfg = RigConfig::default_rig().map_err(|e| e.to_string())?;
    cfg.seed = args.seed;
    if args.no_noise {
        cfg.noise = NoiseConfig::off();
    }
    let max_mm = cfg.mode.max_depth_mm;
    let mut rig =
        SimRig::new(cfg, Arc::new(ProceduralWalk::new(args.seed))).map_err(|e| e.to_string())?;
    let mut pipe = Box::new(CloudPipeline::new(PipelineConfig::default(), rig.volume));
    let models = rig.camera_models();
    for _ in 0..=args.frame {
        rig.trigger.fire().map_err(|e| e.to_string())?;
        for cam in rig.cameras.iter_mut() {
            cam.render_latest().map_err(|e| e.to_string())?;
        }
    }
    std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    for cam in rig.cameras.iter() {
        let f = cam.frame().map_err(|e| e.to_string())?;
        let (w, h) = (f.ir.size().width() as u32, f.ir.size().height() as u32);
        let id = cam.model().id();
        write_grey_png(
            &args.out.join(format!("cam{id}_ir.png")),
            w,
            h,
            f.ir.pixels(),
        )?;
        write_grey_png(
            &args.out.join(format!("cam{id}_depth.png")),
            w,
            h,
            &depth_to_grey(f.depth.pixels(), max_mm),
        )?;
    }
    let stats = pipe.capture_and_process(&mut rig.cameras, &models);
    for view in View::ALL {
        let name = match view {
            View::Front => "view_front.png",
            View::Back => "view_back.png",
        };
        let side = VIEW_SIZE as u32;
        write_grey_png(
            &args.out.join(name),
            side,
            side,
            &unit_to_grey(pipe.views().view(view)),
        )?;
    }
    println!(
        "frame set {}: {} observations, {} cloud points; wrote {}",
        args.frame,
        pipe.observations().len(),
        stats.fuse.points,
        args.out.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("democap-snapshot: {e}");
            ExitCode::from(70)
        }
    }
}
