//! Records simulated frame sets for the reference-pipeline comparison (see
//! `democap_tools::frames`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use democap_tools::frames::record;

/// Record raw frame sets of the default simulated rig, with the firmware's results.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// Output folder.
    #[arg(long, default_value = "target/bench-frames")]
    out: PathBuf,
    /// Frame sets to record.
    #[arg(long, default_value_t = 16, value_parser = clap::value_parser!(u32).range(1..=1000))]
    sets: u32,
    /// Triggers before the first recorded set.
    #[arg(long, default_value_t = 30)]
    skip: u32,
    /// Triggers between recorded sets.
    #[arg(long, default_value_t = 7, value_parser = clap::value_parser!(u32).range(1..))]
    stride: u32,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let files = match record(args.sets as usize, args.skip as usize, args.stride as usize)
        .and_then(|r| r.files())
    {
        Ok(f) => f,
        Err(e) => {
            eprintln!("democap-record-frames: {e}");
            return ExitCode::from(70);
        }
    };
    if let Err(e) = std::fs::create_dir_all(&args.out) {
        eprintln!(
            "democap-record-frames: cannot create {}: {e}",
            args.out.display()
        );
        return ExitCode::from(73);
    }
    for f in &files {
        let path = args.out.join(&f.name);
        if let Err(e) = std::fs::write(&path, &f.bytes) {
            eprintln!(
                "democap-record-frames: cannot write {}: {e}",
                path.display()
            );
            return ExitCode::from(73);
        }
    }
    println!(
        "wrote {} frame sets ({} files) to {}",
        args.sets,
        files.len(),
        args.out.display()
    );
    ExitCode::SUCCESS
}
