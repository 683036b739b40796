//! The box's control and status endpoint (HTTP/JSON on its own thread) and LAN discovery
//! (a UDP responder). Both read a status snapshot the loop publishes once per status
//! interval with `try_lock`, so a slow client can never stall the loop; recording requests
//! reach the loop through atomics.
//!
//! - `GET /status`: cameras, fps, latency percentiles, drops, sync and calibration state,
//!   recording state.
//! - `GET /config`: the running configuration.
//! - `POST /recording/start`, `POST /recording/stop`: record the pose stream on the box.
//!
//! Anything else gets a 4xx with a JSON error.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde::Serialize;

/// One camera in the status.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CameraStatus {
    pub id: u8,
    pub name: String,
    /// "ok", "late", "missing", "failed" or "lost" in the last frame set.
    pub state: String,
    pub observations_per_frame: f64,
    pub failures: u64,
    /// Frame sets this camera had no frame for by the set's deadline.
    pub missing_sets: u64,
    /// Frames that arrived after their set's deadline (dropped).
    pub late_frames: u64,
    /// Frames dropped on the camera's thread because the capture thread was behind.
    pub dropped_frames: u64,
    /// Gone from the bus (unplugged, node vanished) and waiting to rejoin.
    pub lost: bool,
    /// Times it was lost and rejoined since start, and why it was lost last.
    pub losses: u64,
    pub rejoins: u64,
    pub last_loss: String,
}

/// What `GET /status` returns.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Status {
    pub name: String,
    pub version: String,
    pub source: String,
    pub running_secs: f64,
    pub frames: u64,
    pub fps: f64,
    pub latency_ms_p50: f64,
    pub latency_ms_p99: f64,
    pub latency_ms_max: f64,
    pub send_errors: u64,
    pub recorder_drops: u64,
    pub cameras: Vec<CameraStatus>,
    /// Per camera: sync state, clock drift, last grouping error, resyncs (frame grouping by
    /// each camera's own clock, `democap_core::sync`).
    pub sync: String,
    pub calibration: String,
    /// Per camera from the calibration file: grade and reprojection error.
    pub calibration_grades: Vec<String>,
    /// "camera N moved: recalibrate" while a camera disagrees with its calibration.
    pub bumps: Vec<String>,
    pub recording: Option<String>,
    pub recorded_frames: u64,
    /// Frame sets the model solved / could not solve (empty cloud or a failed run).
    pub solved_frames: u64,
    pub not_solved_frames: u64,
    /// Per solved frame set, on average: markers the refinement placed on measured points
    /// (where two cameras' rays meet, or on a camera's own point near it), and body
    /// segments it fitted to measured markers (0 without the model or with `--no-refine`).
    pub measured_markers_per_set: f64,
    pub segments_per_set: f64,
    pub model_failures: u64,
    /// Frame sets dropped between capture and solve because the solver was behind.
    pub dropped_frame_sets: u64,
    /// "starting", "ok", "degraded" or "error" (`democap_core::health`), and why.
    pub state: String,
    pub state_reasons: Vec<String>,
    /// The status LED: "off", "sim: lit|dark, N switches" or the GPIO line.
    pub led: String,
    /// Configuration reloads (SIGHUP) and what the last one did.
    pub reloads: u64,
    pub last_reload: String,
}

/// State shared by the loop and the endpoints.
#[derive(Debug, Default)]
pub struct Shared {
    pub status: Mutex<Status>,
    pub config_json: Mutex<String>,
    pub recording_requested: AtomicBool,
    pub stop: AtomicBool,
    /// New outputs from a reload, for the thread that emits frames (see `output_swap_ready`).
    pub output_swap: Mutex<Option<crate::output::OutputSwap>>,
    /// Set when `output_swap` holds a swap; the emitter checks it once per frame.
    pub output_swap_ready: AtomicBool,
}

fn json_response(code: u16, body: String) -> tiny_http::Response<std::io::Cursor<Vec<u8>>> {
    let mut r = tiny_http::Response::from_string(body).with_status_code(code);
    if let Ok(h) = tiny_http::Header::from_bytes(&b"Content-Type"[..], &b"application/json"[..]) {
        r = r.with_header(h);
    }
    r
}

fn error(code: u16, message: &str) -> tiny_http::Response<std::io::Cursor<Vec<u8>>> {
    json_response(code, serde_json::json!({ "error": message }).to_string())
}

/// Starts the HTTP endpoint on `addr` (only there); returns the bound address.
pub fn start_http(addr: SocketAddr, shared: Arc<Shared>) -> Result<SocketAddr, String> {
    let server = tiny_http::Server::http(addr)
        .map_err(|e| format!("cannot listen for HTTP on {addr}: {e}"))?;
    let bound = server
        .server_addr()
        .to_ip()
        .ok_or_else(|| format!("HTTP listener on {addr} has no IP address"))?;
    std::thread::Builder::new()
        .name("democap-http".into())
        .spawn(move || {
            while !shared.stop.load(Ordering::Relaxed) {
                let request = match server.recv_timeout(Duration::from_millis(200)) {
                    Ok(Some(r)) => r,
                    Ok(None) => continue,
                    Err(_) => break,
                };
                let response = handle(&request, &shared);
                let _ = request.respond(response);
            }
        })
        .map_err(|e| format!("cannot start the HTTP thread: {e}"))?;
    Ok(bound)
}

fn handle(
    request: &tiny_http::Request,
    shared: &Shared,
) -> tiny_http::Response<std::io::Cursor<Vec<u8>>> {
    use tiny_http::Method;
    let path = request.url().split('?').next().unwrap_or("");
    match (request.method(), path) {
        (Method::Get, "/status") => match shared.status.lock() {
            Ok(s) => match serde_json::to_string(&*s) {
                Ok(body) => json_response(200, body),
                Err(e) => error(500, &format!("status: {e}")),
            },
            Err(_) => error(503, "status is being updated; retry"),
        },
        (Method::Get, "/config") => match shared.config_json.lock() {
            Ok(c) => json_response(200, c.clone()),
            Err(_) => error(503, "configuration is being updated; retry"),
        },
        (Method::Post, "/recording/start") => {
            shared.recording_requested.store(true, Ordering::Relaxed);
            json_response(202, r#"{"recording":"starting"}"#.into())
        }
        (Method::Post, "/recording/stop") => {
            shared.recording_requested.store(false, Ordering::Relaxed);
            json_response(202, r#"{"recording":"stopping"}"#.into())
        }
        (_, "/status" | "/config" | "/recording/start" | "/recording/stop") => error(
            405,
            &format!("{} is not allowed on {path}", request.method()),
        ),
        _ => error(
            404,
            &format!("no endpoint {path}: GET /status, GET /config, POST /recording/start|stop"),
        ),
    }
}

/// The discovery request a client sends.
pub const DISCOVERY_REQUEST: &[u8] = b"DMCP?";

/// Answers discovery requests on `addr` with the box's name, version and ports.
pub fn start_discovery(
    addr: SocketAddr,
    reply: String,
    shared: Arc<Shared>,
) -> Result<SocketAddr, String> {
    let socket =
        UdpSocket::bind(addr).map_err(|e| format!("cannot listen for discovery on {addr}: {e}"))?;
    socket
        .set_read_timeout(Some(Duration::from_millis(200)))
        .map_err(|e| format!("discovery socket: {e}"))?;
    let bound = socket
        .local_addr()
        .map_err(|e| format!("discovery socket: {e}"))?;
    std::thread::Builder::new()
        .name("democap-discovery".into())
        .spawn(move || {
            let mut buf = [0u8; 64];
            while !shared.stop.load(Ordering::Relaxed) {
                if let Ok((n, peer)) = socket.recv_from(&mut buf)
                    && &buf[..n] == DISCOVERY_REQUEST
                {
                    let _ = socket.send_to(reply.as_bytes(), peer);
                }
            }
        })
        .map_err(|e| format!("cannot start the discovery thread: {e}"))?;
    Ok(bound)
}
