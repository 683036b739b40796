//! Scores predictions on a dataset split, compares results, and runs the reference
//! baselines (see `democap_tools::eval` and `democap_tools::baselines`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use democap_tools::baselines::{MeanPose, nearest_raw_point};
use democap_tools::dataset::load_rig;
use democap_tools::eval::{
    DatasetTruth, Predictions, Report, compare_markdown, evaluate, report_markdown,
};

/// DeMoCap's metrics for predictions from any source.
#[derive(Parser, Debug)]
#[command(version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Score a folder of predictions (pred_markers_mm.npy and/or pred_joints_mm.npy).
    Score {
        /// The split folder written by democap-dataset.
        #[arg(long)]
        dataset: PathBuf,
        #[arg(long)]
        predictions: PathBuf,
        /// Name of the result in the tables.
        #[arg(long, default_value = "predictions")]
        name: String,
        /// Write the report as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write the report as markdown here (it is printed either way).
        #[arg(long)]
        markdown: Option<PathBuf>,
        /// Score every Nth sample of the split only (predictions made with `predict --every N`).
        #[arg(long, default_value_t = 1)]
        every: usize,
    },
    /// Refine predictions with the cameras' rays (the box's refinement stage,
    /// `democap_core::refine`) and write them as a new predictions folder to score.
    Refine {
        /// The split folder written by democap-dataset.
        #[arg(long)]
        dataset: PathBuf,
        #[arg(long)]
        predictions: PathBuf,
        /// Output folder for the refined predictions.
        #[arg(long)]
        out: PathBuf,
        /// The rig the split was made with (its camera centres); default the built-in rig,
        /// democap-dataset's default.
        #[arg(long)]
        rig: Option<PathBuf>,
        /// Predictions of every Nth sample only (as `score --every`).
        #[arg(long, default_value_t = 1)]
        every: usize,
        /// The refinement's settings (TOML, the keys of `democap run`'s `[refine]` section at
        /// the top level); default the box's defaults.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Where each clip's subject calibration starts: `fresh` (the training split's
        /// template, a new performer: the shipped numbers) or `taught-by-the-clip` (what a
        /// first pass over the same clip taught: a saved calibration loaded, at its best).
        #[arg(long, default_value = "fresh")]
        subject: String,
        /// The rig's rate the refinement is told, Hz: by default the split's (`index.json`'s
        /// `fps`), as the box is told its cameras'. Another rate shows what the settings do
        /// when the box counts frame sets at the wrong rate (30: the settings chosen for
        /// 30 Hz sets, unconverted).
        #[arg(long)]
        rate_hz: Option<f32>,
    },
    /// Count the refinement's tables (visibility prior, body distances) on a split (the
    /// training split) and write them as the Rust source of `firmware/core/src/refine/tables.rs`.
    RefineTables {
        #[arg(long)]
        dataset: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// The rig the split was made with; default the built-in rig.
        #[arg(long)]
        rig: Option<PathBuf>,
    },
    /// Count the refinement's confidence tables on a split's predictions (the training
    /// split's, made by the shipped model) refined with the default settings, and write them
    /// as the Rust source of `firmware/core/src/refine/confidence.rs`.
    ConfidenceTables {
        #[arg(long)]
        dataset: PathBuf,
        /// Predictions folders of the split, each counted (e.g. from all four cameras and
        /// from three: `predict split --cameras 3`).
        #[arg(long, required = true)]
        predictions: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// The rig the split was made with; default the built-in rig.
        #[arg(long)]
        rig: Option<PathBuf>,
    },
    /// Put result files (JSON reports) side by side.
    Compare { reports: Vec<PathBuf> },
    /// Write a reference baseline's predictions for a split.
    Baseline {
        /// mean-pose or nearest-point.
        #[arg(long)]
        kind: String,
        /// The split to predict.
        #[arg(long)]
        dataset: PathBuf,
        /// The training split (for mean-pose).
        #[arg(long)]
        train: Option<PathBuf>,
        /// Output folder for the predictions.
        #[arg(long)]
        out: PathBuf,
    },
}

fn write(path: &Option<PathBuf>, text: &str) -> Result<(), (u8, String)> {
    if let Some(p) = path {
        std::fs::write(p, text).map_err(|e| (73, format!("{}: {e}", p.display())))?;
    }
    Ok(())
}

fn run(cli: Cli) -> Result<(), (u8, String)> {
    match cli.command {
        Command::Score {
            dataset,
            predictions,
            name,
            json,
            markdown,
            every,
        } => {
            let truth = DatasetTruth::load(&dataset)
                .map_err(|e| (66, e))?
                .every(every)
                .map_err(|e| (64, e))?;
            let pred = Predictions::load(&predictions).map_err(|e| (66, e))?;
            let report = evaluate(&name, &truth, &pred).map_err(|e| (65, e))?;
            let md = report_markdown(&report);
            print_out(&md)?;
            write(&markdown, &md)?;
            let text = serde_json::to_string_pretty(&report).map_err(|e| (70, e.to_string()))?;
            write(&json, &text)?;
        }
        Command::Refine {
            dataset,
            predictions,
            out,
            rig,
            every,
            config,
            subject,
            rate_hz,
        } => {
            use democap_tools::refine::{
                SubjectStart, camera_centres, dropped_cameras, refine_predictions_from,
            };
            let start = match subject.as_str() {
                "fresh" => SubjectStart::Fresh,
                "taught-by-the-clip" => SubjectStart::TaughtByTheClip,
                other => {
                    return Err((
                        64,
                        format!("--subject {other}: expected fresh or taught-by-the-clip"),
                    ));
                }
            };
            let settings = match &config {
                Some(p) => {
                    let text = std::fs::read_to_string(p)
                        .map_err(|e| (66, format!("{}: {e}", p.display())))?;
                    toml::from_str::<democap_core::refine::RefineConfig>(&text)
                        .map_err(|e| (65, format!("{}: {}", p.display(), e.to_string().trim())))?
                }
                None => democap_core::refine::RefineConfig::default(),
            };
            let rig = load_rig(rig.as_deref())?;
            let centres = camera_centres(&rig).map_err(|e| (65, e))?;
            let mut truth = DatasetTruth::load(&dataset)
                .map_err(|e| (66, e))?
                .every(every)
                .map_err(|e| (64, e))?;
            if let Some(hz) = rate_hz {
                truth.fps = hz;
            }
            let pred = Predictions::load(&predictions).map_err(|e| (66, e))?;
            let dropped = dropped_cameras(&predictions, truth.len()).map_err(|e| (65, e))?;
            let (refined, totals) = refine_predictions_from(
                &truth,
                &pred,
                dropped.as_deref(),
                &centres,
                settings,
                start,
            )
            .map_err(|e| (65, e))?;
            refined.save(&out).map_err(|e| (73, e))?;
            let n = totals.samples.max(1) as f64;
            eprintln!(
                "refined {} samples into {}: {:.1} triangulated and {:.1} near single-camera points, {:.1} labelled markers per sample ({:.1} of them tracked), {:.1} placed on one camera's ray by tracking; {:.2} segments fitted ({:.2} matched by shape, {:.2} completed by rays, {:.2} labels dropped, {:.2} teaching the subject's templates; {:.1} % of the sets with a camera lost, {:.1} % with two or more){}",
                totals.samples,
                out.display(),
                totals.triangulated as f64 / n,
                totals.single_camera as f64 / n,
                totals.labelled as f64 / n,
                totals.tracked as f64 / n,
                totals.ray_tracked as f64 / n,
                totals.segments as f64 / n,
                totals.segments_matched as f64 / n,
                totals.segments_with_rays as f64 / n,
                totals.segment_dropped as f64 / n,
                totals.subject_taught as f64 / n,
                100.0 * totals.camera_lost as f64 / n,
                100.0 * totals.cameras_lost_two as f64 / n,
                if totals.overflowed > 0 {
                    format!(", {} candidates left out for room", totals.overflowed)
                } else {
                    String::new()
                }
            );
        }
        Command::RefineTables { dataset, out, rig } => {
            use democap_tools::refine::{camera_centres, refine_tables, tables_source};
            let rig_config = load_rig(rig.as_deref())?;
            let centres = camera_centres(&rig_config).map_err(|e| (65, e))?;
            let tables = refine_tables(&dataset, &centres).map_err(|e| (65, e))?;
            let how = format!(
                "democap-eval refine-tables --dataset {}{}",
                dataset.display(),
                rig.as_ref()
                    .map_or(String::new(), |r| format!(" --rig {}", r.display()))
            );
            std::fs::write(&out, tables_source(&tables, &how))
                .map_err(|e| (73, format!("{}: {e}", out.display())))?;
            eprintln!(
                "wrote the refinement's tables from {} samples to {}",
                tables.samples,
                out.display()
            );
        }
        Command::ConfidenceTables {
            dataset,
            predictions,
            out,
            rig,
        } => {
            use democap_tools::refine::{
                camera_centres, confidence_source, confidence_tables, dropped_cameras,
                one_model_sha256,
            };
            let rig_config = load_rig(rig.as_deref())?;
            let centres = camera_centres(&rig_config).map_err(|e| (65, e))?;
            let truth = DatasetTruth::load(&dataset).map_err(|e| (66, e))?;
            let mut loaded = Vec::new();
            let model_sha256 = one_model_sha256(&predictions).map_err(|e| (65, e))?;
            for p in &predictions {
                let pred = Predictions::load(p).map_err(|e| (66, e))?;
                let dropped = dropped_cameras(p, truth.len()).map_err(|e| (65, e))?;
                loaded.push((pred, dropped));
            }
            let runs: Vec<(&Predictions, Option<&[u8]>)> =
                loaded.iter().map(|(p, d)| (p, d.as_deref())).collect();
            let tables = confidence_tables(
                &truth,
                &runs,
                &centres,
                democap_core::refine::RefineConfig::default(),
            )
            .map_err(|e| (65, e))?;
            let how = format!(
                "democap-eval confidence-tables --dataset {}{}{}",
                dataset.display(),
                predictions
                    .iter()
                    .map(|p| format!(" --predictions {}", p.display()))
                    .collect::<String>(),
                rig.as_ref()
                    .map_or(String::new(), |r| format!(" --rig {}", r.display()))
            );
            std::fs::write(&out, confidence_source(&tables, &how, &model_sha256))
                .map_err(|e| (73, format!("{}: {e}", out.display())))?;
            eprintln!(
                "wrote the refinement's confidence tables from {} samples to {}",
                tables.samples,
                out.display()
            );
        }
        Command::Compare { reports } => {
            if reports.is_empty() {
                return Err((64, "compare needs at least one report".into()));
            }
            let mut parsed = Vec::new();
            for p in &reports {
                let text = std::fs::read_to_string(p)
                    .map_err(|e| (66, format!("{}: {e}", p.display())))?;
                let v: serde_json::Value = serde_json::from_str(&text)
                    .map_err(|e| (65, format!("{}: {e}", p.display())))?;
                parsed
                    .push(report_from_json(&v).map_err(|e| (65, format!("{}: {e}", p.display())))?);
            }
            print_out(&compare_markdown(&parsed))?;
        }
        Command::Baseline {
            kind,
            dataset,
            train,
            out,
        } => {
            let split = DatasetTruth::load(&dataset).map_err(|e| (66, e))?;
            let pred = match kind.as_str() {
                "mean-pose" => {
                    let train = train.ok_or((64, "mean-pose needs --train".to_string()))?;
                    let t = DatasetTruth::load(&train).map_err(|e| (66, e))?;
                    MeanPose::fit(&t).map_err(|e| (65, e))?.predict(&split)
                }
                "nearest-point" => nearest_raw_point(&split),
                other => {
                    return Err((
                        64,
                        format!("unknown baseline '{other}': mean-pose or nearest-point"),
                    ));
                }
            };
            pred.save(&out).map_err(|e| (73, e))?;
            eprintln!(
                "wrote {kind} predictions for {} samples to {}",
                split.len(),
                out.display()
            );
        }
    }
    Ok(())
}

/// The headline parts of a JSON report (what `compare` shows).
fn report_from_json(v: &serde_json::Value) -> Result<Report, String> {
    use democap_tools::eval::{AngleMetrics, PositionMetrics};
    let pos = |k: &str| -> Option<PositionMetrics> {
        let m = v.get(k).filter(|m| !m.is_null())?;
        Some(PositionMetrics {
            mean_mm: m["mean_mm"].as_f64().unwrap_or(f64::NAN),
            rms_mm: m["rms_mm"].as_f64().unwrap_or(f64::NAN),
            pck50: m["pck50"].as_f64().unwrap_or(f64::NAN),
            pck_curve: Vec::new(),
            pck_auc: m["pck_auc"].as_f64().unwrap_or(f64::NAN),
            keypoints: m["keypoints"].as_u64().unwrap_or(0) as usize,
            missing: m["missing"].as_u64().unwrap_or(0) as usize,
        })
    };
    let angles = v
        .get("angles")
        .filter(|m| !m.is_null())
        .map(|m| AngleMetrics {
            mean_deg: m["mean_deg"].as_f64().unwrap_or(f64::NAN),
            rms_deg: m["rms_deg"].as_f64().unwrap_or(f64::NAN),
        });
    Ok(Report {
        name: v["name"]
            .as_str()
            .ok_or("not a democap-eval report (no name)")?
            .to_string(),
        split: v["split"].as_str().unwrap_or("?").to_string(),
        samples: v["samples"].as_u64().unwrap_or(0) as usize,
        joints: pos("joints"),
        markers: pos("markers"),
        angles,
        per_joint: Vec::new(),
        per_action: Vec::new(),
        per_region: Vec::new(),
        joint_confidence: None,
        marker_confidence: None,
    })
}

fn print_out(text: &str) -> Result<(), (u8, String)> {
    democap_tools::print_report(text).map_err(|e| (74, format!("stdout: {e}")))
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, e)) => {
            eprintln!("democap-eval: {e}");
            ExitCode::from(code)
        }
    }
}
