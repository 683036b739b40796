//! The shipped models in tract: int8 really runs its convolutions on integer kernels, and both
//! models reproduce onnxruntime's outputs on the stored fixtures (`model/fixtures/`, written by
//! `python -m democap_model.predict fixtures`). The fixture views are rendered here by the
//! firmware's own pipeline from the stored raw clouds, so this also checks that the Rust
//! renderer feeds the model what the training code rendered.

#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::path::{Path, PathBuf};

use democap_core::frame::CaptureVolume;
use democap_core::fuse::CloudPoint;
use democap_core::pipeline::{CloudPipeline, FrameSetStats, PipelineConfig};
use democap_model::{KEYPOINTS, ModelError, PoseModel, ViewPair, sha256_hex};
use democap_tools::npy;
use glam::Vec3;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn load_f32(name: &str) -> (Vec<usize>, Vec<f32>) {
    let bytes = std::fs::read(root().join("fixtures").join(name)).unwrap();
    npy::decode_f32(&bytes).unwrap()
}

/// Views of every fixture cloud, rendered by the core pipeline.
fn fixture_views() -> Vec<Vec<f32>> {
    let offsets: (Vec<usize>, Vec<i64>) =
        npy::decode(&std::fs::read(root().join("fixtures/cloud_offsets.npy")).unwrap()).unwrap();
    let (_, points) = load_f32("cloud_points_mm.npy");
    let (_, norm) = load_f32("normalization.npy");
    let mut pipe = Box::new(CloudPipeline::new(
        PipelineConfig::default(),
        CaptureVolume::default_4m(),
    ));
    let mut out = Vec::new();
    for (i, w) in offsets.1.windows(2).enumerate() {
        let cloud = pipe.cloud_mut();
        cloud.clear();
        for p in points[w[0] as usize * 3..w[1] as usize * 3].chunks_exact(3) {
            assert!(cloud.push(CloudPoint {
                position_world_mm: Vec3::new(p[0], p[1], p[2]),
                camera_mask: 1,
                observation_count: 1,
            }));
        }
        let mut stats = FrameSetStats::default();
        pipe.normalize_and_render(&mut stats);
        let n = pipe.normalization().unwrap();
        // T_N as the training code computed it, bit for bit.
        assert_eq!(
            n.scale.to_array(),
            [norm[i * 6], norm[i * 6 + 1], norm[i * 6 + 2]]
        );
        assert_eq!(
            n.offset.to_array(),
            [norm[i * 6 + 3], norm[i * 6 + 4], norm[i * 6 + 5]]
        );
        out.push(pipe.views().as_slice().to_vec());
    }
    out
}

/// |tract - onnxruntime| on the fixtures.
struct Agreement {
    /// Per fixture: the largest keypoint coordinate difference (normalized units).
    keypoints: Vec<f32>,
    /// Per fixture: the largest confidence difference.
    confidence: Vec<f32>,
}

impl Agreement {
    fn worst_keypoint(&self) -> f32 {
        self.keypoints.iter().copied().fold(0.0, f32::max)
    }
    fn worst_confidence(&self) -> f32 {
        self.confidence.iter().copied().fold(0.0, f32::max)
    }
    /// How many fixtures differ by more than `bound` somewhere.
    fn fixtures_over(&self, bound: f32) -> usize {
        self.keypoints.iter().filter(|d| **d > bound).count()
    }
}

fn compare(model_file: &str, stem: &str, limit: usize) -> Agreement {
    let mut model = PoseModel::load(&root().join(model_file), None, Some(KEYPOINTS)).unwrap();
    let (shape, expected_kp) = load_f32(&format!("{stem}_keypoints.npy"));
    let (_, expected_cf) = load_f32(&format!("{stem}_confidence.npy"));
    assert_eq!(&shape[1..], &[KEYPOINTS, 3]);
    let views = fixture_views();
    assert_eq!(views.len(), shape[0]);
    let mut kp = [[0.0f32; 3]; KEYPOINTS];
    let mut cf = [0.0f32; KEYPOINTS];
    let mut a = Agreement {
        keypoints: Vec::new(),
        confidence: Vec::new(),
    };
    for (i, v) in views.iter().enumerate().take(limit) {
        model.infer(v, &mut kp, &mut cf).unwrap();
        let (mut worst_kp, mut worst_cf) = (0.0f32, 0.0f32);
        for k in 0..KEYPOINTS {
            for axis in 0..3 {
                worst_kp =
                    worst_kp.max((kp[k][axis] - expected_kp[(i * KEYPOINTS + k) * 3 + axis]).abs());
            }
            worst_cf = worst_cf.max((cf[k] - expected_cf[i * KEYPOINTS + k]).abs());
        }
        a.keypoints.push(worst_kp);
        a.confidence.push(worst_cf);
    }
    println!(
        "{model_file}: worst |tract - onnxruntime| over {} fixtures: keypoints {:.2e}, confidence {:.2e}; \
         fixtures over 1e-3: {}; per fixture: {}",
        a.keypoints.len(),
        a.worst_keypoint(),
        a.worst_confidence(),
        a.fixtures_over(1e-3),
        a.keypoints
            .iter()
            .map(|d| format!("{d:.1e}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    a
}

#[test]
fn fp32_matches_onnxruntime_on_the_fixtures() {
    // Float kernels are slow under qemu's soft-float emulation (~20 s per run): the aarch64
    // run compares 6 fixtures in fp32 (int8, below, compares all of them everywhere).
    let limit = if cfg!(target_arch = "aarch64") {
        6
    } else {
        usize::MAX
    };
    let a = compare("democap-fp32.onnx", "democap-fp32", limit);
    let n = a.keypoints.len();
    assert!(n >= 20.min(limit), "{n} fixtures");
    // Normalized units (the body spans ~0.8): 1e-4 is ~0.2 mm.
    let (kp, cf) = (a.worst_keypoint(), a.worst_confidence());
    assert!(kp <= 1e-4, "keypoints differ by {kp}");
    assert!(cf <= 1e-4, "confidences differ by {cf}");
}

#[test]
fn int8_matches_onnxruntime_on_the_fixtures() {
    let a = compare("democap-int8.onnx", "democap-int8", usize::MAX);
    let n = a.keypoints.len();
    assert!(n >= 20, "{n} fixtures");
    // The int8 fixtures are onnxruntime's outputs of the graph as `predict.exact_int8`
    // rewrites it: onnxruntime's own x86 QLinearConv saturates without VNNI and was 2-7e-3 off
    // tract on every fixture. The rewrite sums the integers exactly and requantizes with the
    // float32 scale tract forms (x_scale * w_scale / y_scale), rounding half to even as
    // tract's fixed-point `Scaler` does, so every integer activation should be the same and
    // only the float decoding head (softmax, CoM3D, fusion) may differ, by float rounding.
    // Until session 18 the reference took the scale in float64, and sums near a rounding tie
    // landed a step apart: 3 of 24 fixtures were 1.0-2.3e-3 off. So: as close as the fp32
    // graph, 1e-4 (normalized; ~0.2 mm); the shipped model is within 3e-6. (With the float64
    // scale, the fixtures with some step apart were 3e-5 to 2.3e-3 off, those without 1-3e-6:
    // the bound does not prove bit-equality, it catches all but the smallest step.)
    let (kp, cf) = (a.worst_keypoint(), a.worst_confidence());
    assert!(
        kp <= 1e-4,
        "keypoints differ by {kp} (normalized; 1e-4 is ~0.2 mm): {:?}",
        a.keypoints
    );
    assert!(cf <= 1e-4, "confidences differ by {cf}");
}

#[test]
fn the_two_view_branches_on_two_threads_equal_the_whole_graph() {
    // Each branch is the whole graph's own subgraph (same weights, same scales) and the
    // fusion is done in the graph's operation order, so the results should be identical.
    let limit = if cfg!(target_arch = "aarch64") {
        3
    } else {
        usize::MAX
    };
    let views = fixture_views();
    // Under qemu's soft-float emulation an fp32 run takes ~20 s: there, int8 only.
    let files: &[&str] = if cfg!(target_arch = "aarch64") {
        &["democap-int8.onnx"]
    } else {
        &["democap-int8.onnx", "democap-fp32.onnx"]
    };
    for file in files {
        let mut whole = PoseModel::load(&root().join(file), None, Some(KEYPOINTS)).unwrap();
        let mut pair = ViewPair::load(&root().join(file), KEYPOINTS, None).unwrap();
        let (mut a_kp, mut a_cf) = ([[0.0f32; 3]; KEYPOINTS], [0.0f32; KEYPOINTS]);
        let (mut b_kp, mut b_cf) = ([[0.0f32; 3]; KEYPOINTS], [0.0f32; KEYPOINTS]);
        let mut worst = 0.0f32;
        for v in views.iter().take(limit) {
            whole.infer(v, &mut a_kp, &mut a_cf).unwrap();
            pair.infer(v, &mut b_kp, &mut b_cf).unwrap();
            for k in 0..KEYPOINTS {
                for d in 0..3 {
                    worst = worst.max((a_kp[k][d] - b_kp[k][d]).abs());
                }
                worst = worst.max((a_cf[k] - b_cf[k]).abs());
            }
        }
        println!("{file}: worst |whole - view pair| {worst:.2e}");
        assert!(worst <= 1e-6, "{file}: the view pair differs by {worst}");
    }
    // A model without its branch files is refused naming the missing file.
    let dir = std::env::temp_dir().join(format!("democap-pair-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(
        root().join("democap-int8.view0.onnx"),
        dir.join("m.view0.onnx"),
    )
    .unwrap();
    let e = ViewPair::load(&dir.join("m.onnx"), KEYPOINTS, None).unwrap_err();
    assert!(
        matches!(&e, ModelError::Read { path, .. } if path.ends_with("m.view1.onnx")),
        "{e}"
    );
    // The whole graph is not a branch.
    std::fs::copy(root().join("democap-int8.onnx"), dir.join("m.view1.onnx")).unwrap();
    let e = ViewPair::load(&dir.join("m.onnx"), KEYPOINTS, None).unwrap_err();
    assert!(matches!(e, ModelError::Shape { .. }), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn int8_runs_every_convolution_on_an_integer_kernel() {
    let model = PoseModel::load(&root().join("democap-int8.onnx"), None, Some(KEYPOINTS)).unwrap();
    let r = model.kernel_report();
    assert_eq!(r.unlowered_convolutions, 0, "{}", model.describe());
    // Not on tract's AMX kernel, which segfaults on this machine (PoseModel::load keeps it off).
    assert_eq!(r.amx_matmuls, 0, "{}", model.describe());
    assert_eq!(
        r.float_matmuls,
        0,
        "float matmuls left:\n{}",
        model.describe()
    );
    assert!(
        r.integer_matmuls >= 20,
        "only {} integer matmuls:\n{}",
        r.integer_matmuls,
        model.describe()
    );
    // And the fp32 model really is float: the check can tell the two apart.
    let fp32 = PoseModel::load(&root().join("democap-fp32.onnx"), None, Some(KEYPOINTS)).unwrap();
    let f = fp32.kernel_report();
    assert_eq!(f.integer_matmuls, 0);
    assert!(f.float_matmuls >= 20);
    // The kernels are named for the start-up log: integer ones for int8, float ones for fp32.
    assert!(!r.kernels.is_empty(), "{}", model.describe());
    assert!(
        r.kernels.iter().all(|k| k.contains("mmm_i32_")),
        "{:?}",
        r.kernels
    );
    assert!(
        f.kernels.iter().all(|k| k.contains("mmm_f32_")),
        "{:?}",
        f.kernels
    );
    let mut sorted = r.kernels.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted, r.kernels);
    // Each load timed one warm run (both views).
    assert!(model.run_micros_at_load() > 0 && fp32.run_micros_at_load() > 0);
}

#[test]
fn a_missing_corrupt_or_wrong_model_is_refused_by_name() {
    let dir = std::env::temp_dir().join(format!("democap-model-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let missing = dir.join("nope.onnx");
    let e = PoseModel::load(&missing, None, Some(KEYPOINTS)).unwrap_err();
    assert!(matches!(e, ModelError::Read { .. }), "{e}");
    assert!(e.to_string().contains("nope.onnx"), "{e}");

    let good = std::fs::read(root().join("democap-int8.onnx")).unwrap();
    let corrupt = dir.join("corrupt.onnx");
    std::fs::write(&corrupt, &good[..good.len() / 3]).unwrap();
    let e = PoseModel::load(&corrupt, None, Some(KEYPOINTS)).unwrap_err();
    assert!(matches!(e, ModelError::Load { .. }), "{e}");
    assert!(e.to_string().contains("corrupt.onnx"), "{e}");

    let e = PoseModel::load(
        &root().join("democap-int8.onnx"),
        Some(&"0".repeat(64)),
        Some(KEYPOINTS),
    )
    .unwrap_err();
    assert!(matches!(e, ModelError::Checksum { .. }), "{e}");
    let ok = PoseModel::load(
        &root().join("democap-int8.onnx"),
        Some(&sha256_hex(&good)),
        Some(KEYPOINTS),
    );
    assert!(ok.is_ok(), "{:?}", ok.err());

    let e = PoseModel::load(&root().join("democap-int8.onnx"), None, Some(19)).unwrap_err();
    assert!(matches!(e, ModelError::Shape { .. }), "{e}");

    let mut m = ok.unwrap();
    let mut kp = [[0.0f32; 3]; KEYPOINTS];
    let mut cf = [0.0f32; KEYPOINTS];
    let e = m.infer(&[0.0; 10], &mut kp, &mut cf).unwrap_err();
    assert!(matches!(e, ModelError::Run { .. }), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The refinement's confidence tables (`democap_core::refine::{JOINT,MARKER}_CONFIDENCE`)
/// are counted on the shipped int8 model's predictions of the training split: a new model
/// must be shipped with a new count (model/README.md, "Confidence"), or its confidences are
/// some other model's.
#[test]
fn the_confidence_tables_were_counted_on_the_shipped_int8_model() {
    let shipped = sha256_hex(&std::fs::read(root().join("democap-int8.onnx")).unwrap());
    assert_eq!(
        democap_core::refine::COUNTED_ON_MODEL_SHA256,
        shipped,
        "the confidence tables were counted on another model's predictions: count them again \
         on this model's (democap-eval confidence-tables, model/README.md \"Confidence\")"
    );
}
