//! Fits the 53-marker placement on the SFU take and writes the simulator's table.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use democap_tools::placement_fit::{fit_sfu, report_markdown, table_source};

/// Fit where each marker sits on its bone, from real Vicon data.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// The shared data folder.
    #[arg(long, default_value = "../shared/data")]
    data: PathBuf,
    /// Where to write the generated table.
    #[arg(long, default_value = "board/sim/src/placement_table.rs")]
    table: PathBuf,
    /// Only print the report.
    #[arg(long)]
    dry_run: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let fits = match fit_sfu(&args.data) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("democap-fit-placement: {e}");
            return ExitCode::from(66);
        }
    };
    if let Err(e) = democap_tools::print_report(&report_markdown(&fits)) {
        eprintln!("democap-fit-placement: stdout: {e}");
        return ExitCode::from(74);
    }
    if !args.dry_run {
        if let Err(e) = std::fs::write(&args.table, table_source(&fits)) {
            eprintln!("democap-fit-placement: {}: {e}", args.table.display());
            return ExitCode::from(73);
        }
        eprintln!("wrote {}", args.table.display());
    }
    ExitCode::SUCCESS
}
