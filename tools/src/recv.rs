//! The host receiver: listens for a box's pose frames (unicast or a multicast group),
//! shows a live status line, writes every accepted datagram ahead to `<prefix>.dmcp`
//! (flushed per frame, so nothing acknowledged is lost on a crash or a signal), and on stop
//! exports the recording to CSV, TRC, BVH and C3D. It counts rejected datagrams and frames
//! missed by sequence number.

use std::io::Write as _;
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use democap_core::wire::{FLAG_SIMULATED_TRUTH, decode};

use crate::export::{Sample, write_bvh, write_c3d, write_csv, write_trc};

/// Output formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Csv,
    Trc,
    Bvh,
    C3d,
}

impl Format {
    pub fn parse_list(s: &str) -> Result<Vec<Self>, String> {
        s.split(',')
            .filter(|f| !f.is_empty())
            .map(|f| match f.trim() {
                "csv" => Ok(Self::Csv),
                "trc" => Ok(Self::Trc),
                "bvh" => Ok(Self::Bvh),
                "c3d" => Ok(Self::C3d),
                other => Err(format!("unknown format '{other}': csv, trc, bvh or c3d")),
            })
            .collect()
    }
}

#[derive(Clone, Debug)]
pub struct RecvOptions {
    pub listen: SocketAddr,
    /// Multicast group to join.
    pub group: Option<Ipv4Addr>,
    /// Record to `<prefix>.dmcp` and export to `<prefix>.<format>`.
    pub record_prefix: Option<PathBuf>,
    pub formats: Vec<Format>,
    /// Stop after this many frames.
    pub frames: Option<u64>,
    /// Stop after this long.
    pub seconds: Option<f64>,
    /// Stop when nothing arrived for this long (after the first frame).
    pub idle_secs: f64,
    /// Print a status line every second.
    pub live: bool,
    /// Frame rate written into the exports.
    pub rate_hz: f64,
    pub stop: Arc<AtomicBool>,
}

#[derive(Clone, Debug, Default)]
pub struct RecvSummary {
    pub received: u64,
    pub rejected: u64,
    /// Frames missing between the first and last sequence numbers received.
    pub missed: u64,
    pub simulated_truth: bool,
    pub samples: Vec<Sample>,
    pub files: Vec<PathBuf>,
}

/// Binds the receiving socket (separately, so a caller can bind before the sender starts).
pub fn bind(listen: SocketAddr, group: Option<Ipv4Addr>) -> Result<UdpSocket, String> {
    let socket = UdpSocket::bind(listen).map_err(|e| format!("cannot listen on {listen}: {e}"))?;
    if let Some(g) = group {
        socket
            .join_multicast_v4(&g, &Ipv4Addr::UNSPECIFIED)
            .map_err(|e| format!("cannot join multicast group {g}: {e}"))?;
    }
    socket
        .set_read_timeout(Some(Duration::from_millis(100)))
        .map_err(|e| format!("socket: {e}"))?;
    Ok(socket)
}

/// Receives until a stop condition, then exports.
pub fn receive(socket: &UdpSocket, opts: &RecvOptions) -> Result<RecvSummary, String> {
    let mut summary = RecvSummary::default();
    let mut log = match &opts.record_prefix {
        Some(prefix) => {
            if let Some(dir) = prefix.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
            }
            let path = prefix.with_extension("dmcp");
            let f = std::fs::File::create(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            summary.files.push(path);
            Some(std::io::BufWriter::new(f))
        }
        None => None,
    };
    let started = Instant::now();
    let mut last_arrival = Instant::now();
    let mut first_trigger = None;
    let mut first_seq: Option<u32> = None;
    let mut last_seq = 0u32;
    let mut last_line = Instant::now();
    let mut line_frames = 0u64;
    let mut latency_ms = Vec::new();
    let mut buf = [0u8; 2048];
    loop {
        if opts.stop.load(Ordering::Relaxed)
            || opts.frames.is_some_and(|n| summary.received >= n)
            || opts
                .seconds
                .is_some_and(|s| started.elapsed().as_secs_f64() >= s)
            || (summary.received > 0 && last_arrival.elapsed().as_secs_f64() >= opts.idle_secs)
        {
            break;
        }
        let n = match socket.recv_from(&mut buf) {
            Ok((n, _)) => n,
            Err(e)
                if e.kind() == std::io::ErrorKind::WouldBlock
                    || e.kind() == std::io::ErrorKind::TimedOut =>
            {
                continue;
            }
            Err(e) => return Err(format!("receive: {e}")),
        };
        let d = match decode(&buf[..n]) {
            Ok(d) => d,
            Err(_) => {
                summary.rejected += 1;
                continue;
            }
        };
        last_arrival = Instant::now();
        if let Some(w) = log.as_mut() {
            w.write_all(&(n as u16).to_le_bytes())
                .and_then(|_| w.write_all(&buf[..n]))
                .and_then(|_| w.flush())
                .map_err(|e| format!("recording: {e}"))?;
        }
        summary.received += 1;
        summary.simulated_truth |= d.flags & FLAG_SIMULATED_TRUTH != 0;
        let first = *first_trigger.get_or_insert(d.frame.stamps.trigger_nanos);
        match first_seq {
            None => first_seq = Some(d.frame.sequence),
            Some(_) if d.frame.sequence > last_seq + 1 => {
                summary.missed += (d.frame.sequence - last_seq - 1) as u64;
            }
            _ => {}
        }
        last_seq = last_seq.max(d.frame.sequence);
        latency_ms.push(d.frame.stamps.sent_offset_nanos as f64 / 1e6);
        summary.samples.push(Sample::from_frame(&d.frame, first));
        line_frames += 1;
        if opts.live && last_line.elapsed() >= Duration::from_secs(1) {
            let secs = last_line.elapsed().as_secs_f64();
            latency_ms.sort_unstable_by(f64::total_cmp);
            let p50 = latency_ms
                .get(latency_ms.len() / 2)
                .copied()
                .unwrap_or(f64::NAN);
            let conf: f64 = d
                .frame
                .joints
                .iter()
                .map(|j| j.confidence as f64)
                .sum::<f64>()
                / d.frame.joints.len().max(1) as f64
                / 255.0;
            let weakest = d
                .frame
                .joints
                .iter()
                .min_by_key(|j| j.confidence)
                .map(|j| {
                    format!(
                        ", weakest {} {:.2}",
                        democap_core::body::JOINT_NAMES
                            .get(j.joint as usize)
                            .unwrap_or(&"?"),
                        j.confidence as f64 / 255.0
                    )
                })
                .unwrap_or_default();
            eprintln!(
                "recv: {:.1} fps, box latency p50 {p50:.2} ms, {} frames, {} missed, {} rejected, \
                 {} markers, joint confidence mean {conf:.2}{weakest}{}",
                line_frames as f64 / secs,
                summary.received,
                summary.missed,
                summary.rejected,
                d.frame.markers.len(),
                if summary.simulated_truth {
                    " (simulated truth)"
                } else {
                    ""
                }
            );
            latency_ms.clear();
            line_frames = 0;
            last_line = Instant::now();
        }
    }
    if let Some(mut w) = log.take() {
        w.flush().map_err(|e| format!("recording: {e}"))?;
    }
    if let Some(prefix) = &opts.record_prefix {
        for f in &opts.formats {
            let (ext, result) = match f {
                Format::Csv => (
                    "csv",
                    write_csv(&prefix.with_extension("csv"), &summary.samples),
                ),
                Format::Trc => (
                    "trc",
                    write_trc(
                        &prefix.with_extension("trc"),
                        &summary.samples,
                        opts.rate_hz,
                    ),
                ),
                Format::Bvh => (
                    "bvh",
                    write_bvh(
                        &prefix.with_extension("bvh"),
                        &summary.samples,
                        opts.rate_hz,
                    ),
                ),
                Format::C3d => (
                    "c3d",
                    write_c3d(
                        &prefix.with_extension("c3d"),
                        &summary.samples,
                        opts.rate_hz as f32,
                    ),
                ),
            };
            result?;
            summary.files.push(prefix.with_extension(ext));
        }
    }
    Ok(summary)
}

/// Asks for boxes at `address` (a broadcast address on a LAN) and returns their replies.
pub fn discover(
    address: SocketAddr,
    timeout: Duration,
) -> Result<Vec<(SocketAddr, String)>, String> {
    let socket = UdpSocket::bind(("0.0.0.0", 0)).map_err(|e| format!("discovery socket: {e}"))?;
    socket
        .set_broadcast(true)
        .map_err(|e| format!("discovery socket: {e}"))?;
    socket
        .set_read_timeout(Some(timeout))
        .map_err(|e| format!("discovery socket: {e}"))?;
    socket
        .send_to(b"DMCP?", address)
        .map_err(|e| format!("discovery request to {address}: {e}"))?;
    let mut found = Vec::new();
    let mut buf = [0u8; 2048];
    while let Ok((n, peer)) = socket.recv_from(&mut buf) {
        found.push((peer, String::from_utf8_lossy(&buf[..n]).to_string()));
    }
    Ok(found)
}
