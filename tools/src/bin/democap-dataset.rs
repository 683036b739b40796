//! Generates a training or evaluation split (see `democap_tools::dataset`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use democap_tools::dataset::{
    DATASET_FPS, DatasetOptions, Split, default_out_dir, generate, load_rig,
};

/// Real motion through the capture simulator into DeMoCap-style samples.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// train, val, test (Bandai-Namco splits) or sfu (the real-placement SFU take).
    #[arg(long)]
    split: String,
    /// Output folder; the split is written to <out>/<split>/.
    #[arg(long, default_value = default_out_dir().to_str().unwrap_or("target/datasets"))]
    out: PathBuf,
    /// The shared data folder.
    #[arg(long, default_value = "../shared/data")]
    data: PathBuf,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Rig description (TOML); the built-in four-camera cross if not given.
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Only the first N clips.
    #[arg(long)]
    limit_clips: Option<usize>,
    /// Replace an existing split.
    #[arg(long)]
    force: bool,
    /// Samples per second of each clip: Bandai clips (30 fps) are sampled between their
    /// frames, the SFU take (120 Hz) at every Nth frame (a rate that divides 120).
    #[arg(long, default_value_t = DATASET_FPS)]
    fps: f64,
}

fn run(args: &Args) -> Result<(), (u8, String)> {
    let split = Split::parse(&args.split).map_err(|e| (64, e))?;
    let rig = load_rig(args.rig.as_deref())?;
    let summary = generate(&DatasetOptions {
        data_dir: args.data.clone(),
        out_dir: args.out.clone(),
        split,
        seed: args.seed,
        rig,
        limit_clips: args.limit_clips,
        fps: args.fps,
        force: args.force,
        progress: true,
    })
    .map_err(|e| (65, e))?;
    println!(
        "{}: {} clips, {} samples, {} cloud points ({:.1} per sample), {:.1} s",
        summary.dir.display(),
        summary.clips,
        summary.samples,
        summary.cloud_points,
        summary.cloud_points as f64 / summary.samples as f64,
        summary.seconds
    );
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, e)) => {
            eprintln!("democap-dataset: {e}");
            ExitCode::from(code)
        }
    }
}
