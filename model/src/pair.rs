//! The two views on two threads: the model's per-view branches (`NAME.view0.onnx`,
//! `NAME.view1.onnx`, cut from the exported graph by `model/democap_model/split_views.py`),
//! the front one on the calling thread and the back one on a helper thread of its own, then
//! the graph's own view fusion in the same operation order:
//!
//! `x = (x_front + 1 - x_back) * 0.5`, `y = (y_front + y_back) * 0.5`,
//! `z = (z_front + 1 - z_back) * 0.5`, `confidence = min(c_front, c_back)`.
//!
//! The helper (`democap-view1`) owns its tract state and input tensor; the hand-over is one
//! mutex and condition variable around preallocated buffers, so a call allocates nothing of
//! its own (tract's per-node tensors aside, as in [`crate::PoseModel`]).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};

use democap_core::render::VIEW_SIZE;
use tract_onnx::prelude::*;

use crate::{ModelError, RecycledInput, read_model, runnable};

/// Floats in one view.
pub const VIEW_LEN: usize = VIEW_SIZE * VIEW_SIZE;

/// One branch: a plan, its state and its recycled input tensor.
struct Branch {
    path: PathBuf,
    state: TypedSimpleState,
    input: RecycledInput,
    keypoints: usize,
}

impl Branch {
    fn load(
        path: &Path,
        expected_sha256: Option<&str>,
        keypoints: usize,
    ) -> Result<Self, ModelError> {
        let (inference, _sha256) = read_model(path, expected_sha256)?;
        let load = |detail: String| ModelError::Load {
            path: path.to_owned(),
            detail,
        };
        let shape = |detail: String| ModelError::Shape {
            path: path.to_owned(),
            detail,
        };
        if inference.inputs.len() != 1 || inference.outputs.len() != 4 {
            return Err(shape(format!(
                "{} inputs and {} outputs, a view branch has 1 (view) and 4 (x, y, z, confidence)",
                inference.inputs.len(),
                inference.outputs.len()
            )));
        }
        let typed = inference
            .with_input_fact(0, f32::fact([1, 1, VIEW_SIZE, VIEW_SIZE]).into())
            .and_then(|m| m.into_typed())
            .map_err(|e| shape(format!("input is not f32 [1, 1, 160, 160]: {e:#}")))?;
        for i in 0..4 {
            let fact = typed
                .output_fact(i)
                .map_err(|e| shape(format!("output {i}: {e:#}")))?;
            let dims: Option<Vec<usize>> = fact.shape.as_concrete().map(<[usize]>::to_vec);
            if fact.datum_type != f32::datum_type() || dims.as_deref() != Some(&[1, keypoints]) {
                return Err(shape(format!(
                    "output {i} is {:?} {:?}, expected f32 [1, {keypoints}]",
                    fact.datum_type, fact.shape
                )));
            }
        }
        let (_plan, state) = runnable(typed, path)?;
        let input =
            RecycledInput::new([1, 1, VIEW_SIZE, VIEW_SIZE]).map_err(|e| load(format!("{e:#}")))?;
        Ok(Self {
            path: path.to_owned(),
            state,
            input,
            keypoints,
        })
    }

    /// Runs the branch on one view; `out` gets x, y, z and confidence, `keypoints` each.
    fn run(&mut self, view: &[f32], out: &mut [f32]) -> Result<(), ModelError> {
        let fail = |detail: String| ModelError::Run {
            path: self.path.clone(),
            detail,
        };
        let input = self.input.fill(view).map_err(|e| fail(format!("{e:#}")))?;
        let outputs = self
            .state
            .run(tvec!(input))
            .map_err(|e| fail(format!("{e:#}")))?;
        let k = self.keypoints;
        for (i, o) in outputs.iter().enumerate().take(4) {
            let s = o
                .try_as_plain_ram()
                .and_then(|v| v.as_slice::<f32>())
                .map_err(|e| fail(format!("output {i}: {e:#}")))?;
            if s.len() != k {
                return Err(fail(format!("output {i} holds {} values", s.len())));
            }
            out[i * k..][..k].copy_from_slice(s);
        }
        Ok(())
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Phase {
    Idle,
    Pending,
    Done,
    Exit,
}

struct Slot {
    phase: Phase,
    view: Vec<f32>,
    out: Vec<f32>,
    error: Option<ModelError>,
}

type Shared = Arc<(Mutex<Slot>, Condvar)>;

/// The model's two view branches, one per thread. Same contract as
/// [`crate::PoseModel::infer`].
pub struct ViewPair {
    front: Branch,
    front_out: Vec<f32>,
    shared: Shared,
    helper: Option<std::thread::JoinHandle<()>>,
    keypoints: usize,
    back_path: PathBuf,
}

impl std::fmt::Debug for ViewPair {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ViewPair")
            .field("front", &self.front.path)
            .field("back", &self.back_path)
            .field("keypoints", &self.keypoints)
            .finish_non_exhaustive()
    }
}

/// The two branch files of an exported model: `NAME.onnx` -> `NAME.view0.onnx`,
/// `NAME.view1.onnx`.
pub fn branch_paths(model: &Path) -> [PathBuf; 2] {
    let stem = model
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    [0, 1].map(|v| model.with_file_name(format!("{stem}.view{v}.onnx")))
}

impl ViewPair {
    /// Loads both branches of `model` (see [`branch_paths`]), starts the helper thread
    /// (`on_helper_start` runs on it once its branch is loaded, before the first run) and
    /// warms both up.
    pub fn load(
        model: &Path,
        keypoints: usize,
        on_helper_start: Option<fn()>,
    ) -> Result<Self, ModelError> {
        let [front_path, back_path] = branch_paths(model);
        let front = Branch::load(&front_path, None, keypoints)?;
        let shared: Shared = Arc::new((
            Mutex::new(Slot {
                phase: Phase::Idle,
                view: vec![0.0; VIEW_LEN],
                out: vec![0.0; 4 * keypoints],
                error: None,
            }),
            Condvar::new(),
        ));
        let theirs = shared.clone();
        let (loaded_tx, loaded_rx) = std::sync::mpsc::sync_channel::<Result<(), ModelError>>(1);
        let path = back_path.clone();
        let helper = std::thread::Builder::new()
            .name("democap-view1".into())
            .spawn(move || {
                // The branch is optimized on the thread that runs it: tract 0.23's AMX int8
                // kernels fault when a plan optimized on one thread first runs on another.
                let mut back = match Branch::load(&path, None, keypoints) {
                    Ok(b) => {
                        let _ = loaded_tx.send(Ok(()));
                        b
                    }
                    Err(e) => {
                        let _ = loaded_tx.send(Err(e));
                        return;
                    }
                };
                let mut view = vec![0.0f32; VIEW_LEN];
                let mut out = vec![0.0f32; 4 * keypoints];
                if let Some(f) = on_helper_start {
                    f();
                }
                let (lock, cv) = &*theirs;
                loop {
                    {
                        let Ok(mut slot) = lock.lock() else { return };
                        while slot.phase != Phase::Pending && slot.phase != Phase::Exit {
                            slot = match cv.wait(slot) {
                                Ok(s) => s,
                                Err(_) => return,
                            };
                        }
                        if slot.phase == Phase::Exit {
                            return;
                        }
                        view.copy_from_slice(&slot.view);
                    }
                    let result = back.run(&view, &mut out);
                    let Ok(mut slot) = lock.lock() else { return };
                    slot.out.copy_from_slice(&out);
                    slot.error = result.err();
                    slot.phase = Phase::Done;
                    cv.notify_all();
                }
            })
            .map_err(|e| ModelError::Load {
                path: back_path.clone(),
                detail: format!("starting the second view's thread: {e}"),
            })?;
        match loaded_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                let _ = helper.join();
                return Err(e);
            }
            Err(_) => {
                let _ = helper.join();
                return Err(ModelError::Load {
                    path: back_path,
                    detail: "the second view's thread stopped while loading".into(),
                });
            }
        }
        let mut pair = Self {
            front,
            front_out: vec![0.0; 4 * keypoints],
            shared,
            helper: Some(helper),
            keypoints,
            back_path,
        };
        let zeros = vec![0.0f32; 2 * VIEW_LEN];
        let mut kp = vec![[0.0f32; 3]; keypoints];
        let mut cf = vec![0.0f32; keypoints];
        for _ in 0..2 {
            pair.infer(&zeros, &mut kp, &mut cf)?;
        }
        Ok(pair)
    }

    pub fn keypoints(&self) -> usize {
        self.keypoints
    }

    /// Both views (front then back, [2, 1, 160, 160] as one slice) to fused keypoints.
    pub fn infer(
        &mut self,
        views: &[f32],
        keypoints: &mut [[f32; 3]],
        confidence: &mut [f32],
    ) -> Result<(), ModelError> {
        let k = self.keypoints;
        if views.len() != 2 * VIEW_LEN || keypoints.len() != k || confidence.len() != k {
            return Err(ModelError::Run {
                path: self.front.path.clone(),
                detail: format!(
                    "buffer sizes {} / {} / {}, expected {} / {k} / {k}",
                    views.len(),
                    keypoints.len(),
                    confidence.len(),
                    2 * VIEW_LEN
                ),
            });
        }
        let poisoned = || ModelError::Run {
            path: self.back_path.clone(),
            detail: "the second view's thread is gone".into(),
        };
        let (lock, cv) = &*self.shared;
        {
            let mut slot = lock.lock().map_err(|_| poisoned())?;
            slot.view.copy_from_slice(&views[VIEW_LEN..]);
            slot.phase = Phase::Pending;
            cv.notify_all();
        }
        let front = self.front.run(&views[..VIEW_LEN], &mut self.front_out);
        let mut slot = lock.lock().map_err(|_| poisoned())?;
        while slot.phase == Phase::Pending {
            slot = cv.wait(slot).map_err(|_| poisoned())?;
        }
        slot.phase = Phase::Idle;
        if let Some(e) = slot.error.take() {
            return Err(e);
        }
        front?;
        let (f, b) = (&self.front_out, &slot.out);
        for (i, (kp, c)) in keypoints.iter_mut().zip(confidence.iter_mut()).enumerate() {
            kp[0] = ((f[i] + 1.0) - b[i]) * 0.5;
            kp[1] = (f[k + i] + b[k + i]) * 0.5;
            kp[2] = ((f[2 * k + i] + 1.0) - b[2 * k + i]) * 0.5;
            *c = f[3 * k + i].min(b[3 * k + i]);
        }
        Ok(())
    }
}

impl Drop for ViewPair {
    fn drop(&mut self) {
        let (lock, cv) = &*self.shared;
        if let Ok(mut slot) = lock.lock() {
            slot.phase = Phase::Exit;
            cv.notify_all();
        }
        if let Some(h) = self.helper.take() {
            let _ = h.join();
        }
    }
}
