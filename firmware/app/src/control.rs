//! The box's control and status endpoint (HTTP/JSON on its own thread) and LAN discovery
//! (a UDP responder). Both read a status snapshot the loop publishes once per status
//! interval with `try_lock`, so a slow client can never stall the loop; recording requests
//! reach the loop through atomics.
//!
//! - `GET /status`: cameras, fps, latency percentiles, drops, sync and calibration state,
//!   recording state.
//! - `GET /config`: the running configuration.
//! - `POST /recording/start`, `POST /recording/stop`: record the pose stream on the box.
//! - `GET /subject`: the subject calibration so far, as a file (`crate::subject`) to keep
//!   for this performer; `PUT /subject` with such a file starts from it; `POST
//!   /subject/reset` starts from the training split's template (a new performer); `POST
//!   /subject/save` writes it to the box's file for this performer (`--subject`). These
//!   reach the solve thread through a mutex it only `try_lock`s and an atomic flag.
//!
//! Anything else gets a 4xx with a JSON error.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use democap_core::refine::SubjectCalibration;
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

/// The subject calibration in the status (`democap_core::refine`, step 11).
#[derive(Clone, Debug, Default, Serialize)]
pub struct SubjectStatus {
    /// Markers whose place on their segment fits have taught (of `markers_with_template`).
    pub taught_markers: usize,
    pub markers_with_template: usize,
    /// Segments with a taught marker (of `segments_with_template`).
    pub taught_segments: usize,
    pub segments_with_template: usize,
    /// The farthest a taught marker sits from the training split's template, mm.
    pub largest_offset_mm: f64,
    /// Segment fits per solved frame set that taught the calibration, this interval.
    pub teaching_fits_per_set: f64,
    /// Calibrations loaded (`--subject`, `PUT /subject`), resets and saves since start.
    pub loads: u64,
    pub resets: u64,
    pub saves: u64,
    /// Where `POST /subject/save` writes (`--subject`, `[model] subject`), if anywhere.
    pub file: Option<String>,
}

impl SubjectStatus {
    pub fn of(s: &SubjectCalibration, teaching_fits_per_set: f64, shared: &Shared) -> Self {
        let (taught_segments, segments_with_template) = s.taught_segments();
        Self {
            taught_markers: s.taught_markers(),
            markers_with_template: (0..democap_core::body::MARKER_COUNT)
                .filter(|&i| SubjectCalibration::has_template(i))
                .count(),
            taught_segments,
            segments_with_template,
            largest_offset_mm: f64::from(s.largest_offset_mm()),
            teaching_fits_per_set,
            loads: shared.subject_loads.load(Ordering::Relaxed),
            resets: shared.subject_resets.load(Ordering::Relaxed),
            saves: shared.subject_saves.load(Ordering::Relaxed),
            file: shared
                .subject_file
                .as_ref()
                .map(|p| p.display().to_string()),
        }
    }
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
    /// The last status interval's mean joint confidence (the mean chance a joint is within
    /// 50 mm, from what the refinement measured of it); `null` when nothing was refined.
    pub joint_confidence: Option<f64>,
    /// What that says of how well the cameras cover the performer: "good", "partial",
    /// "poor" or "unknown" (`democap_core::health::Coverage`).
    pub coverage: String,
    /// The subject calibration; `null` when no refinement runs.
    pub subject: Option<SubjectStatus>,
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
    /// The refinement's subject calibration as the solve thread last left it (`None`: no
    /// refinement runs).
    pub subject: Mutex<Option<SubjectCalibration>>,
    /// A calibration to start from (`PUT /subject`), checked; `subject_load_ready` says
    /// it is there.
    pub subject_load: Mutex<Option<SubjectCalibration>>,
    pub subject_load_ready: AtomicBool,
    pub subject_reset_requested: AtomicBool,
    /// Loads and resets the solve thread applied, and saves to `subject_file`.
    pub subject_loads: AtomicU64,
    pub subject_resets: AtomicU64,
    pub subject_saves: AtomicU64,
    /// The performer's calibration file (`--subject`), where `POST /subject/save` writes.
    pub subject_file: Option<std::path::PathBuf>,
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
                let mut request = match server.recv_timeout(Duration::from_millis(200)) {
                    Ok(Some(r)) => r,
                    Ok(None) => continue,
                    Err(_) => break,
                };
                let response = handle(&mut request, &shared);
                let _ = request.respond(response);
            }
        })
        .map_err(|e| format!("cannot start the HTTP thread: {e}"))?;
    Ok(bound)
}

/// Why the subject endpoints have nothing to act on.
const NO_SUBJECT: &str =
    "no subject calibration: the refinement is not running (--no-refine, or --model off)";

/// The subject calibration as the solve thread last left it, or the answer why there is
/// none (409 without refinement, 503 while it is being updated).
fn current_subject(
    shared: &Shared,
) -> Result<SubjectCalibration, tiny_http::Response<std::io::Cursor<Vec<u8>>>> {
    match shared.subject.lock() {
        Ok(s) => s.ok_or_else(|| error(409, NO_SUBJECT)),
        Err(_) => Err(error(
            503,
            "the subject calibration is being updated; retry",
        )),
    }
}

/// A `PUT /subject` body, checked: the calibration, or the status and error to answer.
fn read_subject(request: &mut tiny_http::Request) -> Result<SubjectCalibration, (u16, String)> {
    use std::io::Read;
    let mut body = Vec::new();
    let limit = crate::subject::MAX_FILE_BYTES as u64;
    request
        .as_reader()
        .take(limit + 1)
        .read_to_end(&mut body)
        .map_err(|e| (400, format!("cannot read the request body: {e}")))?;
    if body.len() as u64 > limit {
        return Err((
            413,
            format!("a subject calibration is at most {limit} bytes"),
        ));
    }
    let text = std::str::from_utf8(&body)
        .map_err(|_| (400, "the subject calibration is not UTF-8 text".to_string()))?;
    crate::subject::parse(text).map_err(|e| (400, e))
}

fn handle(
    request: &mut tiny_http::Request,
    shared: &Shared,
) -> tiny_http::Response<std::io::Cursor<Vec<u8>>> {
    use tiny_http::Method;
    let path = request.url().split('?').next().unwrap_or("").to_string();
    let path = path.as_str();
    let refining = || shared.subject.lock().map(|s| s.is_some()).unwrap_or(false);
    match (request.method().clone(), path) {
        (Method::Get, "/subject") => match current_subject(shared) {
            Ok(s) => json_response(200, crate::subject::to_json(&s)),
            Err(e) => e,
        },
        (Method::Put, "/subject") => {
            if !refining() {
                return error(409, NO_SUBJECT);
            }
            match read_subject(request) {
                Ok(s) => {
                    let taught = s.taught_markers();
                    match shared.subject_load.lock() {
                        Ok(mut slot) => *slot = Some(s),
                        Err(_) => {
                            return error(503, "a subject calibration is being loaded; retry");
                        }
                    }
                    // The later of a reset and a load wins.
                    shared
                        .subject_reset_requested
                        .store(false, Ordering::Release);
                    shared.subject_load_ready.store(true, Ordering::Release);
                    json_response(
                        202,
                        serde_json::json!({ "subject": "loading", "taught_markers": taught })
                            .to_string(),
                    )
                }
                Err((code, message)) => error(code, &message),
            }
        }
        (Method::Post, "/subject/save") => {
            let Some(path) = shared.subject_file.as_ref() else {
                return error(
                    409,
                    "no subject calibration file to save to: start the box with --subject FILE \
                     ([model] subject); GET /subject gives the calibration to keep elsewhere",
                );
            };
            let subject = match current_subject(shared) {
                Ok(s) => s,
                Err(e) => return e,
            };
            match crate::subject::save(path, &subject) {
                Ok(()) => {
                    shared.subject_saves.fetch_add(1, Ordering::Relaxed);
                    json_response(
                        200,
                        serde_json::json!({
                            "subject": "saved",
                            "file": path.display().to_string(),
                            "taught_markers": subject.taught_markers(),
                        })
                        .to_string(),
                    )
                }
                Err(e) => error(500, &e),
            }
        }
        (Method::Post, "/subject/reset") => {
            if !refining() {
                return error(409, NO_SUBJECT);
            }
            shared.subject_load_ready.store(false, Ordering::Release);
            shared
                .subject_reset_requested
                .store(true, Ordering::Release);
            json_response(202, r#"{"subject":"resetting"}"#.into())
        }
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
        (
            _,
            "/status" | "/config" | "/recording/start" | "/recording/stop" | "/subject"
            | "/subject/reset" | "/subject/save",
        ) => error(
            405,
            &format!("{} is not allowed on {path}", request.method()),
        ),
        _ => error(
            404,
            &format!(
                "no endpoint {path}: GET /status, GET /config, POST /recording/start|stop, \
                 GET|PUT /subject, POST /subject/reset|save"
            ),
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
