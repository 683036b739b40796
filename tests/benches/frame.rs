//! The whole frame and its stages on recorded simulated frame sets, for the side-by-side
//! comparison with the Python reference pipeline (`tools/bench-reference.sh` runs both).
//!
//! `cargo bench -p democap-tests --bench frame -- [FRAMES_DIR] [OUT.json]` (defaults:
//! `target/bench-frames`, written by `democap-record-frames`, and `target/bench/rust.json`).
//! Every figure is the median of per-call times over all recorded sets, in microseconds:
//! - the stages: detect (four cameras), fuse, T_N, render, CoM3D decode (on the golden
//!   heatmaps, as the Python side), encode;
//! - the stages around the model together (detect x4, fuse, T_N, render, inverse T_N,
//!   encode), as the Python reference does them;
//! - the model (tract int8 and fp32, both views) on the recorded views, on the calling thread
//!   with the system allocator and with the firmware's model pool (the binary's global
//!   allocator, installed here too), and with tract's matrix products on two threads;
//! - the whole frame: the stages, the model and the firmware's solve step (inverse T_N,
//!   joint orientations, camera masks, confidences) and encode, one core; and with the two
//!   views' branches on two threads (`democap_model::ViewPair`).

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

use democap::alloc::{CountingAllocator, Role, reserve_model_pool, with_role};
use democap::hot::{Job, Solver};
use democap_core::body::{JOINT_COUNT, KEYPOINT_COUNT, MARKER_COUNT};
use democap_core::decode::{Keypoint, decode_com3d};
use democap_core::detect::{DetectScratch, Observations, detect_markers};
use democap_core::fuse::{RawCloud, fuse_observations};
use democap_core::normalize::Normalization;
use democap_core::pipeline::{CameraInput, CloudPipeline};
use democap_core::render::{RenderScratch, ViewMaps, render_views};
use democap_core::wire::{JointSample, MAX_DATAGRAM_BYTES, MarkerSample, PoseFrame, encode};
use democap_model::{PoseModel, ViewPair};
use democap_tools::frames::Recording;
use democap_tools::npy;
use glam::Vec3;

const REPEAT: usize = 20;

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

fn median_us(sets: usize, repeat: usize, mut f: impl FnMut(usize)) -> f64 {
    for i in 0..sets.min(3) {
        f(i);
    }
    let mut samples: Vec<f64> = (0..sets * repeat)
        .map(|k| {
            let t = Instant::now();
            f(k % sets);
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    samples.sort_unstable_by(f64::total_cmp);
    samples[samples.len() / 2]
}

fn fail(what: &str, e: impl std::fmt::Display) -> ! {
    eprintln!("frame bench: {what}: {e}");
    std::process::exit(70)
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let frames_dir = args
        .first()
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("target/bench-frames"));
    let out = args
        .get(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("target/bench/rust.json"));
    let rec = Recording::read(&frames_dir).unwrap_or_else(|e| {
        fail(
            "reading the recording (make one with `cargo run --release -p democap-tools --bin democap-record-frames`)",
            e,
        )
    });
    let n = rec.sets.len();
    if let Err(e) = reserve_model_pool(64 << 20) {
        fail("model pool", e);
    }
    let inputs: Vec<Vec<CameraInput<'_>>> = (0..n)
        .map(|i| rec.inputs(i).unwrap_or_else(|e| fail("frames", e)))
        .collect();
    let mut results: Vec<(String, f64)> = Vec::new();

    // Per-stage inputs, made once.
    let mut pipe = Box::new(CloudPipeline::new(rec.config, rec.volume));
    let mut observations: Vec<Observations> = Vec::new();
    let mut clouds: Vec<Vec<Vec3>> = Vec::new();
    let mut norms: Vec<Normalization> = Vec::new();
    let mut views: Vec<Vec<f32>> = Vec::new();
    for set in &inputs {
        pipe.process(set);
        let mut o = Observations::new();
        for ob in pipe.observations().as_slice() {
            o.push(*ob);
        }
        observations.push(o);
        clouds.push(
            pipe.cloud()
                .points()
                .iter()
                .map(|p| p.position_world_mm)
                .collect(),
        );
        norms.push(
            pipe.normalization()
                .copied()
                .unwrap_or_else(|| fail("recording", "a frame set saw no markers")),
        );
        views.push(pipe.views().as_slice().to_vec());
    }

    let mut scratch = Box::new(DetectScratch::new());
    let mut obs = Observations::new();
    let det = rec.config.detector;
    results.push((
        "detect: four cameras".into(),
        median_us(n, REPEAT, |i| {
            obs.clear();
            for c in &inputs[i] {
                let _ = detect_markers(
                    &c.ir,
                    &c.depth,
                    c.camera,
                    &rec.volume,
                    &det,
                    &mut scratch,
                    &mut obs,
                );
            }
        }),
    ));
    let mut cloud = RawCloud::new();
    results.push((
        "fuse".into(),
        median_us(n, REPEAT * 10, |i| {
            black_box(fuse_observations(
                observations[i].as_slice(),
                &rec.config.fusion,
                &mut cloud,
            ));
        }),
    ));
    let mut normalized: Vec<Vec3> = Vec::with_capacity(256);
    results.push((
        "normalize (T_N + apply)".into(),
        median_us(n, REPEAT * 10, |i| {
            normalized.clear();
            if let Ok(t) =
                Normalization::from_points(clouds[i].iter().copied(), &rec.config.normalization)
            {
                normalized.extend(clouds[i].iter().map(|p| t.normalize(*p)));
            }
            black_box(&normalized);
        }),
    ));
    let normalized_sets: Vec<Vec<Vec3>> = clouds
        .iter()
        .zip(&norms)
        .map(|(c, t)| c.iter().map(|p| t.normalize(*p)).collect())
        .collect();
    let mut rscratch = Box::new(RenderScratch::new());
    let mut maps = Box::new(ViewMaps::new());
    results.push((
        "render: two 160x160 views".into(),
        median_us(n, REPEAT, |i| {
            black_box(render_views(&normalized_sets[i], &mut rscratch, &mut maps));
        }),
    ));
    let read = |name: &str| {
        let p = root.join("tests/golden").join(name);
        std::fs::read(&p)
            .map_err(|e| e.to_string())
            .and_then(|b| npy::decode_f32(&b))
            .unwrap_or_else(|e| fail(&p.display().to_string(), e))
            .1
    };
    let heatmaps = read("decode_heatmaps.npy");
    let dn = read("decode_normalization.npy");
    let decode_norm = Normalization {
        scale: Vec3::new(dn[0], dn[1], dn[2]),
        offset: Vec3::new(dn[3], dn[4], dn[5]),
    };
    let mut kps = [Keypoint::default(); KEYPOINT_COUNT];
    results.push((
        "decode: CoM3D, 72 keypoints x 2 views".into(),
        median_us(n, REPEAT * 5, |_| {
            black_box(decode_com3d(&heatmaps, &decode_norm, &mut kps).is_ok());
        }),
    ));
    let mut frame = PoseFrame::new(1);
    fill_frame(&mut frame, &[Vec3::ZERO; KEYPOINT_COUNT]);
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    results.push((
        "encode: pose frame".into(),
        median_us(n, REPEAT * 10, |_| {
            black_box(encode(0, &frame, &mut buf).map(|b| b.len()).ok());
        }),
    ));
    let keypoints_normalized = [Vec3::splat(0.5); KEYPOINT_COUNT];
    let mut keypoints_mm = [Vec3::ZERO; KEYPOINT_COUNT];
    results.push((
        "stages around the model".into(),
        median_us(n, REPEAT, |i| {
            pipe.process(&inputs[i]);
            if let Some(t) = pipe.normalization() {
                for (mm, kp) in keypoints_mm.iter_mut().zip(&keypoints_normalized) {
                    *mm = t.denormalize(*kp);
                }
            }
            fill_frame(&mut frame, &keypoints_mm);
            black_box(encode(0, &frame, &mut buf).map(|b| b.len()).ok());
        }),
    ));

    // The model alone, then the whole frame, for both models.
    for (kind, file) in [("int8", "democap-int8.onnx"), ("fp32", "democap-fp32.onnx")] {
        let path = root.join("model").join(file);
        let mut model = PoseModel::load(&path, None, Some(KEYPOINT_COUNT))
            .unwrap_or_else(|e| fail("loading the model", e));
        let mut kp = [[0f32; 3]; KEYPOINT_COUNT];
        let mut cf = [0f32; KEYPOINT_COUNT];
        for threads in [1usize, 2] {
            model
                .set_threads(threads, None)
                .unwrap_or_else(|e| fail("threads", e));
            let label = if threads == 1 { "thread" } else { "threads" };
            results.push((
                format!("model {kind} (tract, {threads} {label})"),
                median_us(n, REPEAT / 2, |i| {
                    black_box(model.infer(&views[i], &mut kp, &mut cf).is_ok());
                }),
            ));
            if threads == 1 {
                results.push((
                    format!("model {kind} (tract, 1 thread, model pool)"),
                    median_us(n, REPEAT / 2, |i| {
                        with_role(Role::Model, || {
                            black_box(model.infer(&views[i], &mut kp, &mut cf).is_ok())
                        });
                    }),
                ));
            }
        }
        model
            .set_threads(1, None)
            .unwrap_or_else(|e| fail("threads", e));
        let tag_model_role: fn() = || democap::alloc::set_role(Role::Model);
        let mut pair = ViewPair::load(&path, KEYPOINT_COUNT, Some(tag_model_role))
            .unwrap_or_else(|e| fail("loading the view branches", e));
        results.push((
            format!("model {kind} (two views on two threads)"),
            median_us(n, REPEAT / 2, |i| {
                with_role(Role::Model, || {
                    black_box(pair.infer(&views[i], &mut kp, &mut cf).is_ok())
                });
            }),
        ));
        let mut solver = Solver::new(model);
        let mut job = Job::boxed();
        let mut pair = Some(pair);
        for (label, use_pair) in [("1 thread", false), ("two views on two threads", true)] {
            if use_pair {
                solver.pair = pair.take();
            }
            results.push((
                format!("whole frame, model {kind}, {label}"),
                median_us(n, REPEAT / 2, |i| {
                    pipe.process(&inputs[i]);
                    job.take_cloud(&pipe);
                    job.frame.sequence = i as u32;
                    let ok = solver.solve(&mut job).is_ok();
                    black_box(ok && encode(0, &job.frame, &mut buf).is_ok());
                }),
            ));
        }
    }

    let json = serde_json::Value::Object(
        results
            .iter()
            .map(|(k, v)| (k.clone(), serde_json::json!(v)))
            .collect(),
    );
    if let Some(dir) = out.parent() {
        let _ = std::fs::create_dir_all(dir);
    }
    if let Err(e) = std::fs::write(&out, format!("{json:#}\n")) {
        fail(&out.display().to_string(), e);
    }
    println!("{n} recorded frame sets, {REPEAT} passes per stage");
    println!("| stage | median (us) |");
    println!("|---|---:|");
    for (k, v) in &results {
        println!("| {k} | {v:.1} |");
    }
    println!("(written to {})", out.display());
}

fn fill_frame(frame: &mut PoseFrame, keypoints_mm: &[Vec3; KEYPOINT_COUNT]) {
    frame.markers.clear();
    frame.joints.clear();
    for (i, k) in keypoints_mm.iter().take(MARKER_COUNT).enumerate() {
        let _ = frame.markers.push(MarkerSample {
            label: i as u8,
            position_mm: k.to_array(),
            confidence: 128,
            camera_mask: 0,
        });
    }
    for (i, k) in keypoints_mm
        .iter()
        .skip(MARKER_COUNT)
        .take(JOINT_COUNT)
        .enumerate()
    {
        let _ = frame.joints.push(JointSample {
            joint: i as u8,
            position_mm: k.to_array(),
            orientation_xyzw_i16: [0, 0, 0, 32767],
            confidence: 128,
        });
    }
}
