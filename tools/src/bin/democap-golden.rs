//! Writes the golden vectors (see `democap_tools::golden`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use democap_tools::golden::{GOLDEN_DIR, build};
use democap_tools::protocol_vectors;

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
    let vectors = match protocol_vectors::build()
        .and_then(|v| serde_json::to_string_pretty(&v).map_err(|e| e.to_string()))
    {
        Ok(v) => v + "\n",
        Err(e) => {
            eprintln!("democap-golden: protocol vectors: {e}");
            return ExitCode::from(70);
        }
    };
    let path = std::path::Path::new(protocol_vectors::VECTORS_PATH);
    if let Some(dir) = path.parent() {
        let _ = std::fs::create_dir_all(dir);
    }
    if let Err(e) = std::fs::write(path, vectors) {
        eprintln!("democap-golden: cannot write {}: {e}", path.display());
        return ExitCode::from(73);
    }
    println!("wrote {}", path.display());
    ExitCode::SUCCESS
}
