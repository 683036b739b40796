//! Per-stage timings of the core pipeline on four simulated 848x480 frame pairs.
//!
//! `cargo bench -p democap-tests --bench stages` prints a markdown table (median and p90 of
//! per-call times) and the speed-up of the strip renderer over the straightforward 800x800
//! renderer measured in the same run. Results go to docs/benchmarks.md.

use std::hint::black_box;
use std::sync::Arc;
use std::time::Instant;

use democap_core::body::{JOINT_COUNT, KEYPOINT_COUNT, MARKER_COUNT};
use democap_core::decode::{HEATMAP_CELLS, HEATMAP_SIZE, Keypoint, decode_com3d};
use democap_core::detect::{DetectScratch, DetectorConfig, Observations, detect_markers};
use democap_core::frame::{DepthFrame, IrFrame};
use democap_core::fuse::{FusionConfig, RawCloud, fuse_observations};
use democap_core::heapless::Vec as HVec;
use democap_core::normalize::{Normalization, NormalizationConfig};
use democap_core::pipeline::{CameraInput, CloudPipeline, PipelineConfig};
use democap_core::ports::Trigger;
use democap_core::refine::{RefineConfig, Refiner, camera_centres};
use democap_core::render::{RenderScratch, VIEW_COUNT, ViewMaps, render_views};
use democap_core::wire::{JointSample, MAX_DATAGRAM_BYTES, MarkerSample, PoseFrame, encode};
use democap_sim::{NoiseConfig, ProceduralWalk, RigConfig, SimRig};
use democap_tests::reference::render_views_800;
use glam::Vec3;

struct Timing {
    name: &'static str,
    median_us: f64,
    p90_us: f64,
    iterations: usize,
}

fn time<R>(name: &'static str, iterations: usize, mut f: impl FnMut() -> R) -> Timing {
    for _ in 0..iterations.min(10) {
        black_box(f());
    }
    let mut samples: Vec<f64> = (0..iterations)
        .map(|_| {
            let t = Instant::now();
            black_box(f());
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    samples.sort_unstable_by(f64::total_cmp);
    Timing {
        name,
        median_us: samples[samples.len() / 2],
        p90_us: samples[(samples.len() * 9) / 10],
        iterations,
    }
}

fn main() {
    let mut cfg = match RigConfig::default_rig() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("default rig: {e}");
            std::process::exit(70);
        }
    };
    cfg.noise = NoiseConfig::default();
    let mut rig = match SimRig::new(cfg, Arc::new(ProceduralWalk::new(3))) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("rig: {e}");
            std::process::exit(70);
        }
    };
    let models = rig.camera_models();
    for _ in 0..30 {
        let _ = rig.trigger.fire();
    }
    // Owned copies of the four frame pairs.
    let mut owned: Vec<(Vec<u8>, Vec<u16>)> = Vec::new();
    let mut timings = Vec::new();
    timings.push(time(
        "sim: render one camera (context, not core)",
        30,
        || {
            let _ = rig.cameras[0].render_latest();
            let _ = rig.trigger.fire();
        },
    ));
    for cam in rig.cameras.iter_mut() {
        let _ = cam.render_latest();
        if let Ok(f) = cam.frame() {
            owned.push((f.ir.pixels().to_vec(), f.depth.pixels().to_vec()));
        }
    }
    let size = models[0].intrinsics().size;
    let frames: Vec<(IrFrame<'_>, DepthFrame<'_>)> = owned
        .iter()
        .filter_map(|(ir, d)| {
            Some((
                IrFrame::new(size, ir).ok()?,
                DepthFrame::new(size, 1.0, d).ok()?,
            ))
        })
        .collect();
    let volume = rig.volume;
    let det = DetectorConfig::default();
    let mut scratch = Box::new(DetectScratch::new());
    let mut obs = Observations::new();

    timings.push(time("detect: one camera", 300, || {
        obs.clear();
        let (ir, d) = &frames[0];
        detect_markers(ir, d, &models[0], &volume, &det, &mut scratch, &mut obs).ok()
    }));
    timings.push(time("detect: four cameras", 200, || {
        obs.clear();
        for ((ir, d), m) in frames.iter().zip(models.iter()) {
            let _ = detect_markers(ir, d, m, &volume, &det, &mut scratch, &mut obs);
        }
    }));
    let mut cloud = RawCloud::new();
    let fusion = FusionConfig::default();
    timings.push(time("fuse", 2000, || {
        fuse_observations(obs.as_slice(), &fusion, &mut cloud)
    }));
    // The refinement with the cameras' rays, on stand-in predictions (the cloud's own
    // points 20 mm off as the 53 markers, its centroid as every joint): its cost is in the
    // cloud's pairs of rays and the labelling, not in where the predictions came from.
    let centres = camera_centres(&models);
    let pts = cloud.points();
    let stand_in: [Vec3; MARKER_COUNT] = std::array::from_fn(|i| {
        pts.get(i % pts.len().max(1))
            .map_or(Vec3::ZERO, |p| p.position_world_mm + Vec3::splat(20.0))
    });
    let centroid = pts.iter().map(|p| p.position_world_mm).sum::<Vec3>() / pts.len().max(1) as f32;
    let mut refiner = Box::new(Refiner::new(RefineConfig::default()));
    let mut refined = (0, 0, 0);
    timings.push(time("refine: triangulate + label + carry", 2000, || {
        let mut m = stand_in;
        let mut j = [centroid; JOINT_COUNT];
        let s = refiner.refine(pts, &centres, &mut m, &mut j, false);
        refined = (s.triangulated, s.single_camera, s.labelled);
    }));
    // One row of the refinement on the same stand-ins, each call following the last or not.
    let refine_row = |name: &'static str, r: &mut Refiner, follows: bool| {
        time(name, 2000, || {
            let mut m = stand_in;
            let mut j = [centroid; JOINT_COUNT];
            r.refine(pts, &centres, &mut m, &mut j, follows)
        })
    };
    let with = |config: RefineConfig| Box::new(Refiner::new(config));
    // The same without the segments' shape matches and fits (`segment_min_markers` and
    // `segment_match_min` 0: session 42's stage), for the ratio.
    let mut plain = with(RefineConfig {
        segment_min_markers: 0,
        segment_match_min: 0,
        ..RefineConfig::default()
    });
    timings.push(refine_row(
        "refine: the same without segment fits",
        &mut plain,
        false,
    ));
    // The same with session 44's steps (no near single-camera points, no rays in the
    // segment fits, no subject calibration, the fits' joints alone: `single_camera_sigma_max_mm`,
    // `segment_fit_ray_rounds`, `subject_min_markers` and `joint_model_sigma_mm` 0, and
    // session 44's gates), for the ratio.
    let mut before = with(RefineConfig {
        single_camera_sigma_max_mm: 0.0,
        segment_fit_ray_rounds: 0,
        subject_min_markers: 0,
        joint_model_sigma_mm: 0.0,
        segment_joint_spread_mm: 20.0,
        track_gate_mm: 30.0,
        ..RefineConfig::default()
    });
    timings.push(refine_row(
        "refine: the same with session 44's steps",
        &mut before,
        false,
    ));
    // The same without the rays in the segment fits (`segment_fit_ray_rounds` 0).
    let mut points_only = with(RefineConfig {
        segment_fit_ray_rounds: 0,
        ..RefineConfig::default()
    });
    timings.push(refine_row(
        "refine: the same, the fits without rays",
        &mut points_only,
        false,
    ));
    // The same without subject calibration (`subject_min_markers` 0).
    let mut untaught = with(RefineConfig {
        subject_min_markers: 0,
        ..RefineConfig::default()
    });
    timings.push(refine_row(
        "refine: the same without subject calibration",
        &mut untaught,
        false,
    ));
    // The same cloud again and again, each call following the last: the tracks hold every
    // measured marker (the tracking pass and the rays of the unused points on top).
    timings.push(refine_row(
        "refine: the same, following the last set (tracking)",
        &mut refiner,
        true,
    ));
    // The same without the limb filter (`limb_filter_process_mm` 0), for its cost.
    let mut unfiltered = with(RefineConfig {
        limb_filter_process_mm: 0.0,
        ..RefineConfig::default()
    });
    timings.push(refine_row(
        "refine: the same, following, without the limb filter",
        &mut unfiltered,
        true,
    ));
    // The same without step 0's filter of the model's places (`model_filter_alpha` 1),
    // for its cost.
    let mut unsmoothed = with(RefineConfig {
        model_filter_alpha: 1.0,
        ..RefineConfig::default()
    });
    timings.push(refine_row(
        "refine: the same, following, the model unsmoothed",
        &mut unsmoothed,
        true,
    ));
    // The same at a 90 Hz rig (the settings counted in frame sets converted: `RefineConfig::
    // at_rate`), for that cost.
    let mut at_90 = with(RefineConfig::default());
    if let Err(e) = at_90.set_frame_rate_hz(90.0) {
        eprintln!("refine at 90 Hz: {e}");
        std::process::exit(70);
    }
    timings.push(refine_row(
        "refine: the same, following, at 90 Hz",
        &mut at_90,
        true,
    ));
    let ncfg = NormalizationConfig::default();
    let mut normalized: Vec<Vec3> = Vec::with_capacity(256);
    timings.push(time("normalize (T_N + apply)", 2000, || {
        normalized.clear();
        if let Ok(n) =
            Normalization::from_points(cloud.points().iter().map(|p| p.position_world_mm), &ncfg)
        {
            normalized.extend(
                cloud
                    .points()
                    .iter()
                    .map(|p| n.normalize(p.position_world_mm)),
            );
        }
    }));
    let mut rscratch = Box::new(RenderScratch::new());
    let mut views = Box::new(ViewMaps::new());
    let render = time("render: two 160x160 views (strip renderer)", 300, || {
        render_views(&normalized, &mut rscratch, &mut views)
    });
    let reference = time("render: two views via 800x800 (reference)", 5, || {
        render_views_800(&normalized)
    });
    let ratio = reference.median_us / render.median_us;
    timings.push(render);
    timings.push(reference);
    let heatmaps: Vec<f32> = (0..VIEW_COUNT * KEYPOINT_COUNT * HEATMAP_CELLS)
        .map(|i| ((i % HEATMAP_SIZE) as f32 * 0.37 + (i / 1600) as f32).sin() * 3.0)
        .collect();
    let norm =
        Normalization::from_points(cloud.points().iter().map(|p| p.position_world_mm), &ncfg).ok();
    let mut kps = [Keypoint::default(); KEYPOINT_COUNT];
    if let Some(n) = norm {
        timings.push(time("decode: CoM3D, 72 keypoints x 2 views", 1000, || {
            decode_com3d(&heatmaps, &n, &mut kps)
        }));
    }
    let mut frame = PoseFrame::new(1);
    for (i, k) in kps.iter().take(MARKER_COUNT).enumerate() {
        let _ = frame.markers.push(MarkerSample {
            label: i as u8,
            position_mm: k.position_world_mm.to_array(),
            confidence: 200,
            camera_mask: 0b1111,
        });
    }
    for (i, k) in kps.iter().skip(MARKER_COUNT).take(JOINT_COUNT).enumerate() {
        let _ = frame.joints.push(JointSample {
            joint: i as u8,
            position_mm: k.position_world_mm.to_array(),
            orientation_xyzw_i16: [0, 0, 0, 32767],
            confidence: 200,
        });
    }
    let mut buf = [0u8; MAX_DATAGRAM_BYTES];
    timings.push(time("encode: pose frame (postcard)", 5000, || {
        encode(0, &frame, &mut buf).map(|b| b.len()).ok()
    }));
    let mut pipe = Box::new(CloudPipeline::new(PipelineConfig::default(), volume));
    timings.push(time(
        "frame set: detect x4 + fuse + T_N + render + decode",
        200,
        || {
            let mut inputs: HVec<CameraInput<'_>, 8> = HVec::new();
            for ((ir, d), m) in frames.iter().zip(models.iter()) {
                let _ = inputs.push(CameraInput {
                    camera: m,
                    ir: *ir,
                    depth: *d,
                });
            }
            pipe.process(&inputs);
            if let Some(n) = pipe.normalization() {
                let _ = decode_com3d(&heatmaps, n, &mut kps);
            }
        },
    ));

    println!(
        "four 848x480 frame pairs, {} observations, {} cloud points ({} triangulated, {} near single-camera, {} labelled)\n",
        obs.len(),
        cloud.len(),
        refined.0,
        refined.1,
        refined.2
    );
    println!("| stage | median (us) | p90 (us) | calls |");
    println!("|---|---:|---:|---:|");
    for t in &timings {
        println!(
            "| {} | {:.1} | {:.1} | {} |",
            t.name, t.median_us, t.p90_us, t.iterations
        );
    }
    println!("\nstrip renderer vs 800x800 reference (same run, same cloud): {ratio:.0}x faster");
}
