//! `democap`: the box's binary and its only composition root: it picks the concrete
//! adapters (today the simulated rig; the D415s and the GPIO trigger when present) and wires
//! them to the core's pipeline.
//!
//! Exit codes follow sysexits(3), so systemd and scripts can act on them: 0 ok, 2 usage,
//! 66 an input file is missing or unreadable, 70 internal error, 78 bad configuration.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod run;

/// Four D415s and a marker suit in, labelled markers and a skeleton out.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the capture loop (the default). With no cameras attached it runs the built-in
    /// simulated rig.
    Run(RunArgs),
}

#[derive(clap::Args, Debug, Default)]
pub struct RunArgs {
    /// Rig description (TOML) for the simulated rig; the built-in four-camera cross if not
    /// given.
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Stop after this many frame sets (default: run until Ctrl-C / SIGTERM).
    #[arg(long)]
    pub frames: Option<u64>,
    /// Run as fast as the CPU allows instead of at the camera rate.
    #[arg(long)]
    pub fast: bool,
    /// Turn every simulated noise source off.
    #[arg(long)]
    pub no_noise: bool,
    /// Seed for the simulated rig and its motion (overrides the rig file's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Seconds between status lines.
    #[arg(long, default_value_t = 1.0)]
    pub status_interval_secs: f64,
}

/// A failure with the exit code it maps to.
#[derive(Debug)]
pub enum AppError {
    /// Bad configuration (78).
    Config(String),
    /// A file could not be read (66).
    Input(String),
    /// Anything else (70).
    Internal(String),
}

impl AppError {
    fn exit_code(&self) -> u8 {
        match self {
            Self::Config(_) => 78,
            Self::Input(_) => 66,
            Self::Internal(_) => 70,
        }
    }
}

impl std::fmt::Display for AppError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Config(m) => write!(f, "configuration error: {m}"),
            Self::Input(m) => write!(f, "cannot read input: {m}"),
            Self::Internal(m) => write!(f, "internal error: {m}"),
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Command::Run(args)) => run::run(&args),
        None => run::run(&RunArgs {
            status_interval_secs: 1.0,
            ..RunArgs::default()
        }),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("democap: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
