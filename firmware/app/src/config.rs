//! `democap run --config FILE`: one TOML file for the rig, the model, the outputs and the
//! scheduling. Unknown keys and bad values are refused with the key named. The file's values
//! replace the flags' defaults; a flag given on the command line with a non-default value
//! wins over the file.
//!
//! ```toml
//! [rig]
//! file = "board/sim/rigs/cross4.toml"   # simulated rig description (when no cameras)
//! seed = 7
//! noise = true
//! calibration = "/var/lib/democap/calibration.toml"  # from `democap calibrate`; when the
//!                                        # file does not exist the box streams uncalibrated
//! set_deadline_ms = 30.0                 # how long a frame set waits for its cameras
//!                                        # (default: 90 % of the frame period)
//! cameras = "auto"                       # "auto": the D415s when present, "sim", "d415"
//! camera_mode = "848x480@90"             # the D415s' mode; the trigger pulses at its rate
//! board = "rpi5"                         # board profile: trigger line (board/profiles)
//! motion = "take.bvh.gz"                 # the simulated rig plays this BVH clip in a loop
//! motion_index = 0                       # as clip N of a split made with `seed`
//!
//! [model]
//! path = "model/democap-int8.onnx"       # or "off": stream the simulator's truth
//! sha256 = "..."                          # optional: refuse any other file
//! pool_mib = 16                           # memory reserved for the model's calls (0: none)
//! view_threads = 1                        # 2: the back view on a thread of its own
//! refine = true                           # false: send the model's output unrefined
//! subject = "/var/lib/democap/alice.json" # optional: this performer's subject calibration
//!                                         # (loaded when there, written by POST
//!                                         # /subject/save; democap::subject)
//!
//! [refine]                                # the refinement's settings, every key optional
//! ray_gate_mm = 5.0                       # (democap_core::refine::RefineConfig; the
//! label_gate_mm = 120.0                   #  defaults were chosen on val)
//!
//! [output]
//! udp = "127.0.0.1:9750"
//! http = "127.0.0.1:9780"
//! discovery = "127.0.0.1:9751"
//! osc = "off"
//! multicast_ttl = 1
//! record_dir = "recordings"
//! status_interval_secs = 1.0
//! status_lines = true    # the per-interval line on stdout (default: off under journald)
//! status_led = "off"     # or "sim", or "CHIP_LABEL:LINE"
//!
//! [scheduling]
//! realtime = false      # SCHED_FIFO for the capture and solve threads
//! priority = 50         # 1..99
//! lock_memory = false   # mlockall(MCL_CURRENT | MCL_FUTURE)
//! ```
//!
//! SIGHUP re-reads the file while the box runs. Applied without a restart: `output.udp`,
//! `output.osc`, `output.record_dir`, `output.status_interval_secs`,
//! `output.status_lines` and `rig.calibration`. Anything else that changed is named in the
//! log as needing a restart. A file that does not parse is refused with its error and the
//! running configuration stays.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::{AppError, RunArgs};

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileConfig {
    rig: Option<RigSection>,
    model: Option<ModelSection>,
    output: Option<OutputSection>,
    scheduling: Option<Scheduling>,
    refine: Option<democap_core::refine::RefineConfig>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigSection {
    file: Option<PathBuf>,
    seed: Option<u64>,
    noise: Option<bool>,
    calibration: Option<PathBuf>,
    set_deadline_ms: Option<f64>,
    cameras: Option<String>,
    camera_mode: Option<String>,
    board: Option<String>,
    motion: Option<PathBuf>,
    motion_index: Option<u64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelSection {
    path: Option<String>,
    sha256: Option<String>,
    pool_mib: Option<u32>,
    view_threads: Option<u8>,
    refine: Option<bool>,
    subject: Option<PathBuf>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct OutputSection {
    udp: Option<String>,
    http: Option<String>,
    discovery: Option<String>,
    osc: Option<String>,
    multicast_ttl: Option<u32>,
    record_dir: Option<PathBuf>,
    status_interval_secs: Option<f64>,
    status_lines: Option<bool>,
    status_led: Option<String>,
}

/// Real-time scheduling of the hot-loop threads.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scheduling {
    pub realtime: bool,
    pub priority: u8,
    pub lock_memory: bool,
}

impl Default for Scheduling {
    fn default() -> Self {
        Self {
            realtime: false,
            priority: 50,
            lock_memory: false,
        }
    }
}

/// Where the model comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum ModelChoice {
    /// No model: the simulated rig's truth is streamed (flagged).
    Off,
    /// This file, checked against the SHA-256 when given. `auto`: found by `--model auto`
    /// among [`default_model_candidates`], so the fp32 file beside it may replace it where the
    /// int8 model cannot keep the frame rate (`run::load_model`).
    File {
        path: PathBuf,
        sha256: Option<String>,
        auto: bool,
    },
}

/// Everything `run` needs beyond [`RunArgs`].
#[derive(Debug, Clone)]
pub struct Settings {
    pub args: RunArgs,
    pub model: ModelChoice,
    pub scheduling: Scheduling,
    /// Memory reserved at start-up for the model's calls, MiB (0: the system allocator).
    pub model_pool_mib: u32,
    /// The per-interval status line on stdout; `None`: on unless stdout/stderr go to the
    /// journal (`JOURNAL_STREAM` set), where one line per state change is said instead.
    pub status_lines: Option<bool>,
    /// The refinement's settings (`[refine]`); used unless `args.no_refine`.
    pub refine: democap_core::refine::RefineConfig,
}

/// Default of `[model] pool_mib`: the shipped model's calls carve about 4.2 MiB of it.
pub const DEFAULT_MODEL_POOL_MIB: u32 = 16;

/// Candidate places of the shipped int8 model, in order: next to the working directory (a
/// checkout), the installed location, and the source tree this binary was built from.
pub fn default_model_candidates() -> [PathBuf; 3] {
    [
        PathBuf::from("model/democap-int8.onnx"),
        PathBuf::from("/usr/share/democap/democap-int8.onnx"),
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../model/democap-int8.onnx"),
    ]
}

fn model_choice(value: &str, sha256: Option<String>) -> Result<ModelChoice, AppError> {
    match value {
        "off" => Ok(ModelChoice::Off),
        "auto" => default_model_candidates()
            .into_iter()
            .find(|p| p.is_file())
            .map(|path| ModelChoice::File {
                path,
                sha256,
                auto: true,
            })
            .ok_or_else(|| {
                AppError::Input(format!(
                    "no model file found (looked for {}); pass --model PATH, or --model off to stream the simulator's truth",
                    default_model_candidates().iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
                ))
            }),
        path => Ok(ModelChoice::File {
            path: PathBuf::from(path),
            sha256,
            auto: false,
        }),
    }
}

/// The settings from the flags and, when `--config` is given, the file.
pub fn settings(cli: &RunArgs) -> Result<Settings, AppError> {
    let mut args = cli.clone();
    let mut scheduling = Scheduling::default();
    let mut model = cli.model.clone();
    let mut sha = cli.model_sha256.clone();
    let mut model_pool_mib = DEFAULT_MODEL_POOL_MIB;
    let mut status_lines = None;
    let mut refine = democap_core::refine::RefineConfig::default();
    if let Some(path) = &cli.config {
        let text = std::fs::read_to_string(path)
            .map_err(|e| AppError::Input(format!("{}: {e}", path.display())))?;
        let file: FileConfig = toml::from_str(&text).map_err(|e| {
            AppError::Config(format!("{}: {}", path.display(), e.to_string().trim()))
        })?;
        let d = RunArgs::default();
        // A flag at its default does not override the file.
        macro_rules! take {
            ($field:ident, $value:expr) => {
                if let Some(v) = $value {
                    if cli.$field == d.$field {
                        args.$field = v;
                    }
                }
            };
        }
        if let Some(r) = file.rig {
            if let Some(f) = r.file
                && cli.rig.is_none()
            {
                args.rig = Some(f);
            }
            if cli.seed.is_none() {
                args.seed = r.seed;
            }
            if let Some(noise) = r.noise
                && !cli.no_noise
            {
                args.no_noise = !noise;
            }
            if let Some(c) = r.calibration
                && cli.calibration.is_none()
            {
                args.calibration = Some(c);
            }
            if cli.set_deadline_ms.is_none() {
                args.set_deadline_ms = r.set_deadline_ms;
            }
            take!(cameras, r.cameras);
            take!(camera_mode, r.camera_mode);
            take!(board, r.board);
            if let Some(m) = r.motion
                && cli.motion.is_none()
            {
                args.motion = Some(m);
            }
            take!(motion_index, r.motion_index);
        }
        if let Some(o) = file.output {
            take!(udp, o.udp);
            take!(http, o.http);
            take!(discovery, o.discovery);
            take!(osc, o.osc);
            take!(multicast_ttl, o.multicast_ttl);
            take!(record_dir, o.record_dir);
            take!(status_interval_secs, o.status_interval_secs);
            take!(status_led, o.status_led);
            status_lines = o.status_lines;
        }
        if let Some(m) = file.model {
            if cli.model == d.model
                && let Some(p) = m.path
            {
                model = p;
            }
            if sha.is_none() {
                sha = m.sha256;
            }
            if let Some(mib) = m.pool_mib {
                if mib > 4096 {
                    return Err(AppError::Config(format!(
                        "{}: model.pool_mib = {mib}: must be 0 (no pool) to 4096",
                        path.display()
                    )));
                }
                model_pool_mib = mib;
            }
            if let Some(t) = m.view_threads {
                if !(1..=2).contains(&t) {
                    return Err(AppError::Config(format!(
                        "{}: model.view_threads = {t}: must be 1 or 2",
                        path.display()
                    )));
                }
                if cli.view_threads == d.view_threads {
                    args.view_threads = t;
                }
            }
            if let Some(r) = m.refine
                && cli.no_refine == d.no_refine
            {
                args.no_refine = !r;
            }
            if let Some(s) = m.subject
                && cli.subject.is_none()
            {
                args.subject = Some(s);
            }
        }
        if let Some(r) = file.refine {
            r.validate()
                .map_err(|e| AppError::Config(format!("{}: {e}", path.display())))?;
            refine = r;
        }
        if let Some(s) = file.scheduling {
            if !(1..=99).contains(&s.priority) {
                return Err(AppError::Config(format!(
                    "{}: scheduling.priority = {}: must be 1..99",
                    path.display(),
                    s.priority
                )));
            }
            scheduling = s;
        }
    }
    if let Some(h) = &sha
        && (h.len() != 64 || !h.chars().all(|c| c.is_ascii_hexdigit()))
    {
        return Err(AppError::Config(format!(
            "model sha256 {h:?}: expected 64 hex digits"
        )));
    }
    if !(args.status_interval_secs.is_finite() && args.status_interval_secs > 0.0) {
        return Err(AppError::Config(
            "status_interval_secs must be a positive number".into(),
        ));
    }
    crate::field::LedChoice::parse(&args.status_led).map_err(AppError::Config)?;
    Ok(Settings {
        model: model_choice(&model, sha)?,
        args,
        scheduling,
        model_pool_mib,
        status_lines,
        refine,
    })
}
