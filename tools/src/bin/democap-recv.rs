//! Receives a democap box's pose frames, shows them live and records them (see
//! `democap_tools::recv`).

use std::net::{Ipv4Addr, SocketAddr};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use clap::Parser;
use democap_tools::recv::{Format, RecvOptions, bind, discover, receive};

/// Receive and record democap pose frames.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// Address to receive pose frames on.
    #[arg(long, default_value = "127.0.0.1:9750")]
    listen: SocketAddr,
    /// Multicast group to join.
    #[arg(long)]
    group: Option<Ipv4Addr>,
    /// Ask for boxes at this address (e.g. 255.255.255.255:9751 on a LAN) and print them.
    #[arg(long)]
    discover: Option<SocketAddr>,
    /// Record to <prefix>.dmcp and export to <prefix>.<format>.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Export formats.
    #[arg(long, default_value = "csv,trc,bvh,c3d")]
    formats: String,
    #[arg(long)]
    frames: Option<u64>,
    #[arg(long)]
    seconds: Option<f64>,
    /// Stop when nothing arrived for this many seconds.
    #[arg(long, default_value_t = 5.0)]
    idle_secs: f64,
    /// Frame rate written into the exports.
    #[arg(long, default_value_t = 30.0)]
    rate_hz: f64,
}

fn run(args: Args) -> Result<(), (u8, String)> {
    if let Some(addr) = args.discover {
        let found = discover(addr, Duration::from_secs(1)).map_err(|e| (69, e))?;
        if found.is_empty() {
            eprintln!("democap-recv: no box answered at {addr}");
        }
        for (peer, reply) in found {
            println!("{peer}: {reply}");
        }
        if args.record.is_none() && args.frames.is_none() && args.seconds.is_none() {
            return Ok(());
        }
    }
    let formats = Format::parse_list(&args.formats).map_err(|e| (64, e))?;
    let stop = Arc::new(AtomicBool::new(false));
    for s in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(s, stop.clone()).map_err(|e| (70, e.to_string()))?;
    }
    let socket = bind(args.listen, args.group).map_err(|e| (69, e))?;
    eprintln!("democap-recv: listening on {}", args.listen);
    let summary = receive(
        &socket,
        &RecvOptions {
            listen: args.listen,
            group: args.group,
            record_prefix: args.record,
            formats,
            frames: args.frames,
            seconds: args.seconds,
            idle_secs: args.idle_secs,
            live: true,
            rate_hz: args.rate_hz,
            stop,
        },
    )
    .map_err(|e| (74, e))?;
    eprintln!(
        "democap-recv: {} frames, {} missed by sequence, {} rejected datagrams",
        summary.received, summary.missed, summary.rejected
    );
    for f in &summary.files {
        println!("{}", f.display());
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, e)) => {
            eprintln!("democap-recv: {e}");
            ExitCode::from(code)
        }
    }
}
