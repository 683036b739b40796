//! The markers-to-pose network on the box: load an exported ONNX model with tract, check it,
//! and run it into caller-owned fixed buffers.
//!
//! The model (exported by `model/democap_model/export.py`) takes the two rendered views as
//! `views: f32 [2, 1, 160, 160]` and returns `keypoints: f32 [K, 3]` (normalized, 53 markers
//! then 19 joints for the shipped markers-to-pose model) and `confidence: f32 [K]` (the softmax
//! peak, min over the two views). The CoM3D decoding and the dual-view fusion are inside the
//! graph; the caller inverts T_N.
//!
//! [`PoseModel::load`] reads the file, verifies an expected SHA-256 when given, checks the
//! input and output shapes, optimizes once, spawns one state and warms it up. After that,
//! [`PoseModel::infer`] copies the views into a tensor it recycles and copies the outputs into
//! the caller's arrays. tract still allocates inside `run()` (one output tensor per node); the
//! firmware serves those allocations from a pool reserved at start-up (`democap::alloc`),
//! proven by `tests/tests/hot_loop_alloc.rs` and reported in docs/benchmarks.md.
//! [`ViewPair`] runs the model's two per-view branches on two threads.

pub mod pair;

pub use pair::{ViewPair, branch_paths};

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use democap_core::render::VIEW_SIZE;
use sha2::{Digest, Sha256};
use tract_onnx::prelude::*;
use tract_onnx::tract_core::tract_linalg::multithread::{Executor, multithread_tract_scope};

/// Keypoints of the markers-to-pose model: 53 markers then 19 joints.
pub const KEYPOINTS: usize = democap_core::body::MARKER_COUNT + democap_core::body::JOINT_COUNT;
/// Floats in the model input: two views of 160 x 160.
pub const INPUT_LEN: usize = 2 * VIEW_SIZE * VIEW_SIZE;

/// Why a model could not be loaded or run. Every variant names the file.
#[derive(Debug)]
pub enum ModelError {
    /// The file could not be read.
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The file's SHA-256 is not the configured one.
    Checksum {
        path: PathBuf,
        expected: String,
        actual: String,
    },
    /// tract could not parse or optimize it (corrupt file, unsupported op).
    Load { path: PathBuf, detail: String },
    /// It parsed, but its inputs or outputs are not the democap model's.
    Shape { path: PathBuf, detail: String },
    /// A run failed.
    Run { path: PathBuf, detail: String },
}

impl fmt::Display for ModelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Read { path, source } => {
                write!(f, "{}: cannot read the model: {source}", path.display())
            }
            Self::Checksum {
                path,
                expected,
                actual,
            } => write!(
                f,
                "{}: SHA-256 is {actual}, the configuration expects {expected} (wrong or corrupt model file)",
                path.display()
            ),
            Self::Load { path, detail } => {
                write!(f, "{}: not a loadable ONNX model: {detail}", path.display())
            }
            Self::Shape { path, detail } => {
                write!(f, "{}: not a democap pose model: {detail}", path.display())
            }
            Self::Run { path, detail } => {
                write!(f, "{}: inference failed: {detail}", path.display())
            }
        }
    }
}

impl std::error::Error for ModelError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Read { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// What the optimized graph runs its convolutions and matrix products on.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct KernelReport {
    /// Matrix-product nodes on an integer (`i32` accumulator) kernel.
    pub integer_matmuls: usize,
    /// Matrix-product nodes on a float kernel.
    pub float_matmuls: usize,
    /// Convolution nodes left as such after optimization (tract lowers them to matmuls).
    pub unlowered_convolutions: usize,
    /// Matrix-product nodes on an Intel AMX kernel (kept at 0: see [`keep_off_amx_int8`]).
    pub amx_matmuls: usize,
    /// Every node, for diagnostics.
    pub nodes: usize,
    /// The distinct matrix-product kernels tract chose, sorted (`avx2_mmm_i32_8x8`, ...).
    pub kernels: Vec<String>,
}

/// tract-linalg 0.23.10's AVX2 integer kernel, the one x86-64 hosts without AVX-512 VNNI
/// run the int8 model on. Its inner loop loads each A column with a legacy-SSE `movq`
/// between 256-bit VEX instructions (`x86_64/fma/avx2_mmm_i32_8x8.S.j2`, line 120), so every
/// step of the loop is an SSE/AVX transition with the upper halves dirty. Hosts that charge
/// for that transition run it tens of times slower: 685 ms for both views on session 41's
/// Zen 3 under KVM against 15.9 ms in fp32, and 61.8 ms with the kernel's eight legacy
/// `movq`/`movd` written in their VEX form (a local build, not shipped: model/README.md,
/// docs/benchmarks.md). tract-linalg 0.23.12 fixes that load, but tract-onnx 0.23.12 needs
/// a tract-extra 0.23.12 that the registry does not have (model/README.md): when the
/// upgrade lands, this kernel is no longer known to be slow.
pub const SSE_AVX_MIXING_KERNEL: &str = "avx2_mmm_i32_8x8";

/// The warning to print when one model run at load time exceeds the frame budget, naming
/// the cost, the budget and, when the int8 model runs on [`SSE_AVX_MIXING_KERNEL`], the known
/// cause and the way out (the fp32 model). `None` within the budget.
pub fn speed_warning(
    kernels: &[String],
    run_micros: u64,
    frame_budget_micros: u64,
) -> Option<String> {
    if run_micros <= frame_budget_micros {
        return None;
    }
    let mut w = format!(
        "one model run takes {:.1} ms at load time, over the {:.1} ms frame budget: \
         frames will queue and skeletons lag or drop",
        run_micros as f64 / 1e3,
        frame_budget_micros as f64 / 1e3
    );
    if kernels.iter().any(|k| k == SSE_AVX_MIXING_KERNEL) {
        w.push_str(&format!(
            "; the int8 model runs on tract's {SSE_AVX_MIXING_KERNEL}, whose inner loop mixes \
             SSE and AVX instructions, which this host makes slow: run the fp32 model instead \
             (`--model model/democap-fp32.onnx`, or `path` under `[model]`), which tract runs on \
             its float kernels"
        ));
    }
    Some(w)
}

/// A loaded, optimized, warmed-up pose model with its one state and recycled input.
pub struct PoseModel {
    path: PathBuf,
    sha256: String,
    plan: Arc<TypedSimplePlan>,
    state: TypedSimpleState,
    input: RecycledInput,
    keypoints: usize,
    /// tract's executor for this model's calls: `None` runs on the calling thread only.
    executor: Option<Executor>,
    threads: usize,
    /// The last warm-up run's wall time.
    run_micros_at_load: u64,
}

impl fmt::Debug for PoseModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PoseModel")
            .field("path", &self.path)
            .field("sha256", &self.sha256)
            .field("keypoints", &self.keypoints)
            .finish_non_exhaustive()
    }
}

/// SHA-256 of a file's bytes, lower-case hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    let mut s = String::with_capacity(64);
    for b in digest {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

/// The model's input tensor, refilled for every run. tract may still hold the previous one
/// (then a fresh tensor is made, and counted).
pub(crate) struct RecycledInput {
    shape: [usize; 4],
    tensor: Arc<Tensor>,
    fresh: u64,
}

impl RecycledInput {
    pub(crate) fn new(shape: [usize; 4]) -> TractResult<Self> {
        Ok(Self {
            shape,
            tensor: Arc::new(Tensor::zero::<f32>(&shape)?),
            fresh: 0,
        })
    }

    /// `data` as the input of the next run.
    pub(crate) fn fill(&mut self, data: &[f32]) -> TractResult<TValue> {
        if Arc::get_mut(&mut self.tensor).is_none() {
            self.tensor = Arc::new(Tensor::zero::<f32>(&self.shape)?);
            self.fresh += 1;
        }
        if let Some(t) = Arc::get_mut(&mut self.tensor) {
            t.try_as_plain_ram_mut()
                .and_then(|mut v| v.as_slice_mut::<f32>().map(|s| s.copy_from_slice(data)))?;
        }
        Ok(self.tensor.clone().into_tvalue())
    }
}

/// Takes tract's Intel AMX int8 kernel out of its pool, once, before the first model is
/// optimized. On a host with AMX (Sapphire Rapids and later, such as this project's
/// development machine) tract-linalg 0.23.10's `avx512amx_mmm_i32_16x16` segfaults on a load
/// of its B tile depending on the memory layout (every run under gdb, which fixes the layout;
/// a test binary one edit apart from a passing one): a read past the end of a packed operand
/// fits that. The box (aarch64) has no AMX; on x86-64 the int8 model then runs on tract's
/// AVX-512 VNNI integer kernel. A `TRACT_CPU_ISA` set in the environment is kept, with
/// `-amx-int8` added.
pub fn keep_off_amx_int8() {
    #[cfg(target_arch = "x86_64")]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            use tract_onnx::tract_core::tract_linalg::knobs::TRACT_CPU_ISA;
            let spec = match TRACT_CPU_ISA.get() {
                Some(s) if !s.trim().is_empty() => format!("{s},-amx-int8"),
                _ => "-amx-int8".to_string(),
            };
            TRACT_CPU_ISA.set(Some(spec));
        });
    }
}

/// The matrix-product kernels an optimized node runs, from its op's debug form
/// (`OptMatMul { .., mmm: [avx512vnni_mmm_i32_16x16], .. }`): `None` for other nodes.
pub fn mmm_kernels(op_debug: &str) -> Option<&str> {
    op_debug.split("mmm: [").nth(1)?.split(']').next()
}

/// Reads an ONNX model, checks its SHA-256 when one is expected, and parses it: the model
/// and the file's SHA-256.
pub(crate) fn read_model(
    path: &Path,
    expected_sha256: Option<&str>,
) -> Result<(InferenceModel, String), ModelError> {
    keep_off_amx_int8();
    let bytes = std::fs::read(path).map_err(|source| ModelError::Read {
        path: path.to_owned(),
        source,
    })?;
    let sha256 = sha256_hex(&bytes);
    if let Some(expected) = expected_sha256
        && !expected.eq_ignore_ascii_case(&sha256)
    {
        return Err(ModelError::Checksum {
            path: path.to_owned(),
            expected: expected.to_owned(),
            actual: sha256,
        });
    }
    let inference = tract_onnx::onnx()
        .model_for_read(&mut std::io::Cursor::new(&bytes))
        .map_err(|e| ModelError::Load {
            path: path.to_owned(),
            detail: format!("{e:#}"),
        })?;
    Ok((inference, sha256))
}

/// Optimizes a checked model once and spawns its one state.
pub(crate) fn runnable(
    typed: TypedModel,
    path: &Path,
) -> Result<(Arc<TypedSimplePlan>, TypedSimpleState), ModelError> {
    let load = |detail: String| ModelError::Load {
        path: path.to_owned(),
        detail,
    };
    let plan = typed
        .into_optimized()
        .and_then(|m| m.into_runnable())
        .map_err(|e| load(format!("optimizing: {e:#}")))?;
    let state = plan
        .spawn()
        .map_err(|e| load(format!("spawning a state: {e:#}")))?;
    Ok((plan, state))
}

impl PoseModel {
    /// Loads, checks and warms up the model at `path`. `expected_sha256` (hex) is verified when
    /// given; `keypoints` is the number of keypoints the caller expects (72 for markers-to-pose;
    /// `None` accepts any, for the ablation models).
    pub fn load(
        path: &Path,
        expected_sha256: Option<&str>,
        keypoints: Option<usize>,
    ) -> Result<Self, ModelError> {
        let (inference, sha256) = read_model(path, expected_sha256)?;
        let load = |detail: String| ModelError::Load {
            path: path.to_owned(),
            detail,
        };
        let shape = |detail: String| ModelError::Shape {
            path: path.to_owned(),
            detail,
        };
        if inference.inputs.len() != 1 {
            return Err(shape(format!(
                "{} inputs, expected 1 (views)",
                inference.inputs.len()
            )));
        }
        if inference.outputs.len() != 2 {
            return Err(shape(format!(
                "{} outputs, expected 2 (keypoints, confidence)",
                inference.outputs.len()
            )));
        }
        let typed = inference
            .with_input_fact(0, f32::fact([2, 1, VIEW_SIZE, VIEW_SIZE]).into())
            .and_then(|m| m.into_typed())
            .map_err(|e| shape(format!("input is not f32 [2, 1, 160, 160]: {e:#}")))?;
        let out_facts = [typed.output_fact(0), typed.output_fact(1)];
        let found = out_facts[1]
            .as_ref()
            .ok()
            .and_then(|f| f.shape.as_concrete().and_then(|d| d.first().copied()))
            .unwrap_or(0);
        let keypoints = keypoints.unwrap_or(found);
        let want: [&[usize]; 2] = [&[keypoints, 3], &[keypoints]];
        for (i, (fact, want)) in out_facts.into_iter().zip(want).enumerate() {
            let fact = fact.map_err(|e| shape(format!("output {i}: {e:#}")))?;
            let dims: Option<Vec<usize>> = fact.shape.as_concrete().map(<[usize]>::to_vec);
            if fact.datum_type != f32::datum_type() || dims.as_deref() != Some(want) {
                return Err(shape(format!(
                    "output {i} is {:?} {:?}, expected f32 {want:?}",
                    fact.datum_type, fact.shape
                )));
            }
        }
        let (plan, state) = runnable(typed, path)?;
        let input =
            RecycledInput::new([2, 1, VIEW_SIZE, VIEW_SIZE]).map_err(|e| load(format!("{e:#}")))?;
        let mut model = Self {
            path: path.to_owned(),
            sha256,
            plan,
            state,
            input,
            keypoints,
            executor: None,
            threads: 1,
            run_micros_at_load: 0,
        };
        model.warm_up()?;
        Ok(model)
    }

    /// The first runs size tract's scratch buffers; the last one is timed.
    fn warm_up(&mut self) -> Result<(), ModelError> {
        let zeros = vec![0.0f32; INPUT_LEN];
        let mut kp = vec![[0.0f32; 3]; self.keypoints];
        let mut conf = vec![0.0f32; self.keypoints];
        for _ in 0..2 {
            let started = std::time::Instant::now();
            self.infer(&zeros, &mut kp, &mut conf)?;
            self.run_micros_at_load = started.elapsed().as_micros() as u64;
        }
        Ok(())
    }

    /// Wall time of one run (both views) at load time, after tract's first run: what the
    /// solve thread will pay per frame on this host, for the start-up log and
    /// [`speed_warning`] (a benchmark it is not: one run, whatever else the host is doing).
    pub fn run_micros_at_load(&self) -> u64 {
        self.run_micros_at_load
    }

    /// Runs tract's matrix products on `threads` worker threads (1: on the calling thread,
    /// the default). `on_worker_start` runs first on each worker (the firmware tags them for
    /// its allocation probe). Warms the model up again.
    pub fn set_threads(
        &mut self,
        threads: usize,
        on_worker_start: Option<fn()>,
    ) -> Result<(), ModelError> {
        if !(1..=64).contains(&threads) {
            return Err(ModelError::Load {
                path: self.path.clone(),
                detail: format!("{threads} threads: must be 1..64"),
            });
        }
        if threads == 1 {
            self.executor = None;
        } else {
            let mut builder = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(|i| format!("democap-tract-{i}"));
            if let Some(f) = on_worker_start {
                builder = builder.start_handler(move |_| f());
            }
            let pool = builder.build().map_err(|e| ModelError::Load {
                path: self.path.clone(),
                detail: format!("starting {threads} tract threads: {e}"),
            })?;
            self.executor = Some(Executor::MultiThread(Arc::new(pool)));
        }
        self.threads = threads;
        self.warm_up()
    }

    /// Threads of tract's matrix products (1: the calling thread only).
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The loaded file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The loaded file's SHA-256.
    pub fn sha256(&self) -> &str {
        &self.sha256
    }

    /// Keypoints per run.
    pub fn keypoints(&self) -> usize {
        self.keypoints
    }

    /// Runs on `views` ([2, 160, 160] row-major, front then back) into the caller's buffers.
    pub fn infer(
        &mut self,
        views: &[f32],
        keypoints: &mut [[f32; 3]],
        confidence: &mut [f32],
    ) -> Result<(), ModelError> {
        let run = |detail: String| ModelError::Run {
            path: self.path.clone(),
            detail,
        };
        if views.len() != INPUT_LEN
            || keypoints.len() != self.keypoints
            || confidence.len() != self.keypoints
        {
            return Err(run(format!(
                "buffer sizes {} / {} / {}, expected {INPUT_LEN} / {k} / {k}",
                views.len(),
                keypoints.len(),
                confidence.len(),
                k = self.keypoints
            )));
        }
        let input = tvec!(self.input.fill(views).map_err(|e| run(format!("{e:#}")))?);
        let outputs = match &self.executor {
            Some(executor) => {
                let state = &mut self.state;
                multithread_tract_scope(executor.clone(), move || state.run(input))
            }
            None => self.state.run(input),
        }
        .map_err(|e| run(format!("{e:#}")))?;
        let (Some(kp), Some(cf)) = (outputs.first(), outputs.get(1)) else {
            return Err(run("fewer than two outputs".to_owned()));
        };
        let kp = kp.try_as_plain_ram().and_then(|v| v.as_slice::<f32>());
        let kp = kp.map_err(|e| run(format!("keypoints: {e:#}")))?;
        let cf = cf.try_as_plain_ram().and_then(|v| v.as_slice::<f32>());
        let cf = cf.map_err(|e| run(format!("confidence: {e:#}")))?;
        if kp.len() != 3 * self.keypoints || cf.len() != self.keypoints {
            return Err(run(format!(
                "outputs hold {} / {} values",
                kp.len(),
                cf.len()
            )));
        }
        for (dst, src) in keypoints.iter_mut().zip(kp.chunks_exact(3)) {
            dst.copy_from_slice(src);
        }
        confidence.copy_from_slice(cf);
        Ok(())
    }

    /// How many times the input tensor could not be recycled (tract still held it).
    pub fn input_reallocations(&self) -> u64 {
        self.input.fresh
    }

    /// Which kernels the optimized graph runs (for the int8 check).
    pub fn kernel_report(&self) -> KernelReport {
        let model = self.plan.model();
        let mut r = KernelReport {
            nodes: model.nodes().len(),
            ..KernelReport::default()
        };
        for node in model.nodes() {
            let name = node.op().name();
            if name == "OptMatMul" || name.contains("MatMul") && !name.contains("Pack") {
                // The kernel names its accumulator: `..._mmm_i32_16x16` vs `..._mmm_f32_...`.
                let info = format!("{:?}", node.op());
                let names = mmm_kernels(&info);
                if names.is_some_and(|k| k.contains("amx")) {
                    r.amx_matmuls += 1;
                }
                let names = names.into_iter().flat_map(|k| k.split(", ")).map(str::trim);
                r.kernels
                    .extend(names.filter(|k| !k.is_empty()).map(str::to_string));
                if info.contains("mmm_i32_") {
                    r.integer_matmuls += 1;
                } else {
                    r.float_matmuls += 1;
                }
            } else if name.contains("Conv") {
                r.unlowered_convolutions += 1;
            }
        }
        r.kernels.sort();
        r.kernels.dedup();
        r
    }

    /// Node names and ops of the optimized graph, one line each (diagnostics).
    pub fn describe(&self) -> String {
        let mut s = String::new();
        for node in self.plan.model().nodes() {
            s.push_str(&format!(
                "{} {} {:?}\n",
                node.name,
                node.op().name(),
                node.op()
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_speed_warning_names_the_cost_the_budget_and_the_known_slow_kernel() {
        let avx2 = vec![SSE_AVX_MIXING_KERNEL.to_string()];
        let vnni = vec!["avx512vnni_mmm_i32_16x16".to_string()];
        // Within the 30 Hz frame budget (33.3 ms): nothing to say, whatever the kernel.
        assert_eq!(speed_warning(&avx2, 33_000, 33_333), None);
        assert_eq!(speed_warning(&vnni, 33_333, 33_333), None);
        // Over it: the cost and the budget in ms; the slow kernel adds its cause and the fix.
        let w = speed_warning(&avx2, 685_000, 33_333).unwrap();
        assert!(w.contains("685.0 ms") && w.contains("33.3 ms"), "{w}");
        assert!(
            w.contains(SSE_AVX_MIXING_KERNEL) && w.contains("democap-fp32.onnx"),
            "{w}"
        );
        let w = speed_warning(&vnni, 40_000, 33_333).unwrap();
        assert!(w.contains("40.0 ms"), "{w}");
        assert!(
            !w.contains("fp32"),
            "no cause is known for this kernel: {w}"
        );
    }
}
