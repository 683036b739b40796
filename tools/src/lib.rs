//! democap's host tools. Everything the box itself runs lives below this crate (core, sim);
//! these are the programs a developer or a training pipeline runs on a PC.

pub mod baselines;
pub mod dataset;
pub mod eval;
pub mod export;
pub mod frames;
pub mod golden;
pub mod npy;
pub mod placement_fit;
pub mod protocol_vectors;
pub mod recv;
pub mod refine;
pub mod snapshot;

/// Prints a report and a newline on stdout. A reader that stops early (`| head`) is not an
/// error: the rest is not printed, and the tool goes on to write the files it was asked for.
pub fn print_report(text: &str) -> std::io::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other,
    }
}
