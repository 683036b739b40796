//! `democap`: the box's binary and its only composition root: it picks the concrete
//! adapters (today the simulated rig; the D415s and the GPIO trigger when present) and wires
//! them to the core's pipeline. See the library docs for the exit codes.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use democap::{RunArgs, run};

/// Counts the hot loop's allocations and serves the model's calls from the memory reserved
/// at start-up (`democap::alloc`); everything else goes to the system allocator unchanged.
#[global_allocator]
static ALLOCATOR: democap::alloc::CountingAllocator = democap::alloc::CountingAllocator;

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
    Run(Box<RunArgs>),
    /// Calibrate the cameras: wave the wand, lay the L-frame on the floor.
    Calibrate(democap::calibrate::CalibrateArgs),
    /// List the cameras on the bus and the board's GPIO lines.
    Devices(democap::devices::DevicesArgs),
    /// Stream every camera for a few seconds and report frame rate, sync and markers.
    Selftest(democap::selftest::SelftestArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Command::Run(args)) => run::run(&args),
        Some(Command::Calibrate(args)) => democap::calibrate::calibrate(&args),
        Some(Command::Devices(args)) => democap::devices::devices(&args),
        Some(Command::Selftest(args)) => democap::selftest::selftest(&args),
        None => run::run(&RunArgs::default()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("democap: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
