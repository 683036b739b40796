//! The box's binary crate: CLI, adapter choice and the run loop. A library too, so the
//! end-to-end tests can run the box in-process.
//!
//! Exit codes follow sysexits(3), so systemd and scripts can act on them: 0 ok, 2 usage,
//! 1 a check failed (`democap selftest`), 65 the data cannot give a good result (a refused
//! calibration), 66 an input file is missing or unreadable, 69 what the command needs is not
//! there (a selftest with no camera), 70 internal error, 78 bad configuration.

use std::path::PathBuf;

pub mod alloc;
pub mod calibrate;
pub mod capture;
pub mod config;
pub mod control;
pub mod devices;
pub mod field;
pub mod hot;
pub mod output;
pub mod real;
pub mod run;
pub mod selftest;
pub mod subject;

#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
    /// Settings file (TOML: [rig], [model], [output], [scheduling]; see `democap::config`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The pose model (ONNX): `auto` finds the shipped int8 model (and runs the fp32 file
    /// beside it instead where tract's int8 kernel is known to be slow on the host and misses
    /// the frame budget), `off` streams the simulator's truth instead.
    #[arg(long, default_value = "auto")]
    pub model: String,
    /// Refuse a model file whose SHA-256 (hex) is not this one.
    #[arg(long)]
    pub model_sha256: Option<String>,
    /// Threads for the model: 1 runs both views on the solve thread; 2 runs the front view
    /// there and the back view on a thread of its own (the model's `.view0/.view1.onnx`
    /// branch files; same results, about half the model time).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub view_threads: u8,
    /// Send the model's markers and joints as they are, without refining them with the
    /// cameras' rays (`democap_core::refine`: markers two cameras saw are triangulated and
    /// labelled, the rest and the joints follow them).
    #[arg(long)]
    pub no_refine: bool,
    /// This performer's subject calibration file (`democap::subject`): when it is there,
    /// the refinement starts from where the performer's markers sit instead of the
    /// training split's template, and goes on learning from there; `POST /subject/save`
    /// writes it (a file not there yet is a performer not calibrated yet).
    #[arg(long)]
    pub subject: Option<PathBuf>,
    /// Rig description (TOML) for the simulated rig; the built-in four-camera cross if not
    /// given.
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Stop after this many frame sets (default: run until Ctrl-C / SIGTERM).
    #[arg(long)]
    pub frames: Option<u64>,
    /// How long after the trigger a frame set waits for its cameras, ms (default: 90 % of
    /// the frame period). A camera without a frame by then is marked missing in
    /// that set, which goes on flagged incomplete.
    #[arg(long)]
    pub set_deadline_ms: Option<f64>,
    /// A simulated camera fault, repeatable: `camN:late=MS` (every frame of camera N
    /// arrives MS ms late) or `camN:stall@K` (camera N stops after K frames).
    #[arg(long)]
    pub sim_fault: Vec<String>,
    /// Run as fast as the CPU allows instead of at the camera rate.
    #[arg(long)]
    pub fast: bool,
    /// Simulated rig only: each frame set waits for all its cameras (but one stalled by
    /// `--sim-fault camN:stall@K`, left out from set K on) and for a free place on the way
    /// to the solve thread, so no set is dropped or cut short and a run gives the same
    /// output for a seed on any machine (as fast as the CPU allows, not at the camera
    /// rate). For measuring the whole loop; ends with its error against the truth.
    #[arg(long)]
    pub lockstep: bool,
    /// Motion for the simulated rig: a BVH file (gzipped or not; the Bandai-Namco or the
    /// SFU skeleton), played in a loop by the subject democap-dataset draws for clip
    /// `--motion-index` of a split made with this run's seed, and placed as it places that
    /// clip. Without it, a procedural walk.
    #[arg(long)]
    pub motion: Option<PathBuf>,
    /// The clip's index in a split (its place in the split's index.json) whose subject,
    /// heading and place `--motion` gets.
    #[arg(long, default_value_t = 0)]
    pub motion_index: u64,
    /// Turn every simulated noise source off.
    #[arg(long)]
    pub no_noise: bool,
    /// Seed for the simulated rig and its motion (overrides the rig file's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Seconds between status lines.
    #[arg(long, default_value_t = 1.0)]
    pub status_interval_secs: f64,
    /// Where pose frames go (IP:port, a multicast group works too), or `off`.
    #[arg(long, default_value = "127.0.0.1:9750")]
    pub udp: String,
    /// TTL of multicast pose frames.
    #[arg(long, default_value_t = 1)]
    pub multicast_ttl: u32,
    /// Address of the control/status endpoint (HTTP/JSON), or `off`.
    #[arg(long, default_value = "127.0.0.1:9780")]
    pub http: String,
    /// Address the box answers discovery requests on, or `off`.
    #[arg(long, default_value = "127.0.0.1:9751")]
    pub discovery: String,
    /// Where OSC bundles of the joints go (IP:port), or `off`.
    #[arg(long, default_value = "off")]
    pub osc: String,
    /// Calibration file (from `democap calibrate`) to use instead of the simulator's exact
    /// camera poses; its cameras are watched for bumps.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Folder for recordings started from the control endpoint.
    #[arg(long, default_value = "recordings")]
    pub record_dir: std::path::PathBuf,
    /// The status LED: `off`, `sim` (simulated, shown in /status) or `CHIP_LABEL:LINE`, a
    /// GPIO output line (steady: ok, 1 Hz: degraded, 5 Hz: error, short flash: starting).
    #[arg(long, default_value = "off")]
    pub status_led: String,
    /// Which cameras: `auto` (the D415s on the bus when there are any and a model is
    /// loaded, else the simulated rig), `sim`, or `d415` (the D415s, or exit 69).
    #[arg(long, default_value = "auto")]
    pub cameras: String,
    /// The D415s' mode, `WIDTHxHEIGHT@FPS` (the trigger pulses at FPS).
    #[arg(long, default_value = "848x480@90")]
    pub camera_mode: String,
    /// Board profile for the trigger line (rpi5, jetson-orin-nano, rock5b).
    #[arg(long, default_value = "rpi5")]
    pub board: String,
}

impl Default for RunArgs {
    fn default() -> Self {
        Self {
            config: None,
            model: "auto".into(),
            model_sha256: None,
            view_threads: 1,
            no_refine: false,
            subject: None,
            rig: None,
            frames: None,
            set_deadline_ms: None,
            sim_fault: Vec::new(),
            fast: false,
            lockstep: false,
            motion: None,
            motion_index: 0,
            no_noise: false,
            seed: None,
            status_interval_secs: 1.0,
            udp: "127.0.0.1:9750".into(),
            multicast_ttl: 1,
            http: "127.0.0.1:9780".into(),
            discovery: "127.0.0.1:9751".into(),
            osc: "off".into(),
            calibration: None,
            record_dir: "recordings".into(),
            status_led: "off".into(),
            cameras: "auto".into(),
            camera_mode: "848x480@90".into(),
            board: "rpi5".into(),
        }
    }
}

/// A failure with the exit code it maps to.
#[derive(Debug)]
pub enum AppError {
    /// Bad configuration (78).
    Config(String),
    /// A file could not be read (66).
    Input(String),
    /// Anything else (70).
    Internal(String),
    /// The data cannot give a good result (65), e.g. a calibration refused with reasons.
    Data(String),
    /// What the command needs is not there (69), e.g. a selftest with no camera.
    Unavailable(String),
    /// A check ran and failed (1), e.g. a camera of the selftest.
    Failed(String),
}

impl AppError {
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::Config(_) => 78,
            Self::Input(_) => 66,
            Self::Internal(_) => 70,
            Self::Data(_) => 65,
            Self::Unavailable(_) => 69,
            Self::Failed(_) => 1,
        }
    }
}

impl std::fmt::Display for AppError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Config(m) => write!(f, "configuration error: {m}"),
            Self::Input(m) => write!(f, "cannot read input: {m}"),
            Self::Internal(m) => write!(f, "internal error: {m}"),
            Self::Data(m) | Self::Unavailable(m) | Self::Failed(m) => write!(f, "{m}"),
        }
    }
}
