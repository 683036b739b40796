//! Writes the golden vectors (see `democap_tools::golden`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use democap_tools::golden::{GOLDEN_DIR, build};

/// Regenerate the golden vectors the training code is checked against.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// Output folder.
    #[arg(long, default_value = GOLDEN_DIR)]
    out: PathBuf,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let files = match build() {
        Ok(f) => f,
        Err(e) => {
            eprintln!("democap-golden: {e}");
            return ExitCode::from(70);
        }
    };
    if let Err(e) = std::fs::create_dir_all(&args.out) {
        eprintln!("democap-golden: cannot create {}: {e}", args.out.display());
        return ExitCode::from(73);
    }
    for f in &files {
        let path = args.out.join(&f.name);
        if let Err(e) = std::fs::write(&path, &f.bytes) {
            eprintln!("democap-golden: cannot write {}: {e}", path.display());
            return ExitCode::from(73);
        }
    }
    println!("wrote {} files to {}", files.len(), args.out.display());
    ExitCode::SUCCESS
}
