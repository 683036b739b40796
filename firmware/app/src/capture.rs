//! Per-camera capture threads and frame-set assembly with a deadline.
//!
//! Each camera runs on a thread of its own (`democap-camN`): it waits for the camera's next
//! frame, copies it into a preallocated buffer and publishes it through a [`Handoff`] of
//! three buffers (drop-oldest, counted). The capture thread fires the trigger, then
//! assembles the frame set of that trigger pulse: for each camera it takes frames until
//! one belongs to this pulse, by the camera's own clock (`sync::FrameGrouper`), or the set's
//! deadline passes. Frames of an older pulse are late: they are dropped and counted. A camera
//! with nothing for this pulse by the deadline is missing from the set. Such sets go on
//! flagged `FLAG_INCOMPLETE`, with the camera's status in the frame; the loop never waits
//! past the deadline for a camera, whether it is late, stalled or gone.
//!
//! The simulated rig can be given faults to exercise this (`--sim-fault`):
//! `camN:late=MS` delays every frame of camera N by MS milliseconds, `camN:stall@K` stops
//! camera N after K frames, and `model:fail-every=K` makes every K-th model call fail (the
//! solve thread flags that frame `FLAG_NOT_SOLVED`, counts it and goes on).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use democap_core::ports::{CameraSource, FrameMeta};
use democap_sim::CameraTruth;
use democap_sim::SimCamera;

use crate::AppError;
use crate::alloc::{Role, set_role};
use crate::hot::Handoff;

/// Buffers per camera hand-off.
const CAMERA_BUFFERS: usize = 3;

/// One camera frame, copied off its capture thread.
#[derive(Debug)]
pub struct CameraBuf {
    pub meta: FrameMeta,
    pub ir: Vec<u8>,
    pub depth: Vec<u16>,
    pub depth_units_mm: f32,
    /// The simulator's truth for this frame.
    pub truth: CameraTruth,
}

/// A simulated fault of one camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// Every frame reaches the host this much later.
    Late { slot: usize, delay: Duration },
    /// The camera delivers this many frames, then nothing.
    Stall { slot: usize, after_frames: u64 },
    /// Every `every`-th model call fails.
    ModelFail { every: u64 },
}

impl Fault {
    /// `camN:late=MS`, `camN:stall@K` or `model:fail-every=K`.
    pub fn parse(text: &str) -> Result<Self, AppError> {
        let bad = |why: &str| {
            AppError::Config(format!(
                "--sim-fault {text:?}: {why} (expected camN:late=MS, camN:stall@FRAMES or model:fail-every=K)"
            ))
        };
        let (cam, what) = text.split_once(':').ok_or_else(|| bad("no ':'"))?;
        if cam == "model" {
            let every = what
                .strip_prefix("fail-every=")
                .and_then(|k| k.parse().ok())
                .filter(|k: &u64| *k >= 1)
                .ok_or_else(|| bad("fail-every= takes a call count of at least 1"))?;
            return Ok(Self::ModelFail { every });
        }
        let slot: usize = cam
            .strip_prefix("cam")
            .and_then(|n| n.parse().ok())
            .ok_or_else(|| bad("the camera must be cam0, cam1, ..."))?;
        if let Some(ms) = what.strip_prefix("late=") {
            let ms: f64 = ms
                .parse()
                .ok()
                .filter(|m: &f64| m.is_finite() && *m >= 0.0 && *m <= 10_000.0)
                .ok_or_else(|| bad("late= takes milliseconds, 0 to 10000"))?;
            Ok(Self::Late {
                slot,
                delay: Duration::from_secs_f64(ms / 1e3),
            })
        } else if let Some(k) = what.strip_prefix("stall@") {
            let after_frames = k.parse().map_err(|_| bad("stall@ takes a frame count"))?;
            Ok(Self::Stall { slot, after_frames })
        } else {
            Err(bad("unknown fault"))
        }
    }

    fn slot(&self) -> Option<usize> {
        match self {
            Self::Late { slot, .. } | Self::Stall { slot, .. } => Some(*slot),
            Self::ModelFail { .. } => None,
        }
    }
}

/// Counters of one camera's capture.
#[derive(Debug, Default)]
pub struct CameraCounters {
    pub delivered: AtomicU64,
    pub errors: AtomicU64,
}

/// The camera threads and their hand-offs.
#[derive(Debug)]
pub struct CameraThreads {
    handoffs: Vec<Arc<Handoff<CameraBuf>>>,
    pub counters: Vec<Arc<CameraCounters>>,
    threads: Vec<std::thread::JoinHandle<()>>,
    stop: Arc<AtomicBool>,
}

/// What the assembly found for one camera of a frame set.
#[derive(Debug)]
pub enum Collected {
    /// A frame of this pulse.
    Frame(Box<CameraBuf>),
    /// Nothing for this pulse by the deadline.
    Missing,
}

impl CameraThreads {
    /// Moves each camera onto its own thread. A thread counts its allocations as hot after
    /// `warm_up_frames` frames.
    pub fn start(
        cameras: Vec<SimCamera>,
        faults: &[Fault],
        warm_up_frames: u64,
    ) -> Result<Self, AppError> {
        if let Some(slot) = faults
            .iter()
            .filter_map(Fault::slot)
            .find(|s| *s >= cameras.len())
        {
            return Err(AppError::Config(format!(
                "--sim-fault: camera {slot} does not exist (the rig has {})",
                cameras.len()
            )));
        }
        let stop = Arc::new(AtomicBool::new(false));
        let mut handoffs = Vec::new();
        let mut counters = Vec::new();
        let mut threads = Vec::new();
        for (slot, mut cam) in cameras.into_iter().enumerate() {
            let pixels = cam.model().intrinsics().size.pixel_count();
            let handoff = Arc::new(Handoff::new(CAMERA_BUFFERS, || {
                Box::new(CameraBuf {
                    meta: FrameMeta::default(),
                    ir: vec![0; pixels],
                    depth: vec![0; pixels],
                    depth_units_mm: 1.0,
                    truth: CameraTruth::default(),
                })
            }));
            let count = Arc::new(CameraCounters::default());
            let delay = faults.iter().find_map(|f| match f {
                Fault::Late { slot: s, delay } if *s == slot => Some(*delay),
                _ => None,
            });
            let stall = faults.iter().find_map(|f| match f {
                Fault::Stall {
                    slot: s,
                    after_frames,
                } if *s == slot => Some(*after_frames),
                _ => None,
            });
            let (h, c, stop) = (handoff.clone(), count.clone(), stop.clone());
            let thread = std::thread::Builder::new()
                .name(format!("democap-cam{slot}"))
                .spawn(move || {
                    let mut frames = 0u64;
                    while !stop.load(Ordering::Relaxed) {
                        if stall.is_some_and(|k| frames >= k) {
                            std::thread::sleep(Duration::from_millis(5));
                            continue;
                        }
                        let mut buf = match cam.next_frame() {
                            Ok(f) => {
                                // A free buffer, or the oldest unread one (dropped, counted).
                                let Some(mut buf) = h.acquire() else {
                                    // Only when the hand-off's lock is poisoned.
                                    c.errors.fetch_add(1, Ordering::Relaxed);
                                    std::thread::sleep(Duration::from_millis(5));
                                    continue;
                                };
                                buf.meta = f.meta;
                                buf.ir.copy_from_slice(f.ir.pixels());
                                buf.depth.copy_from_slice(f.depth.pixels());
                                buf.depth_units_mm = f.depth.depth_units_mm();
                                buf
                            }
                            Err(e) => {
                                if !matches!(e, democap_sim::SimError::NoPulse { .. }) {
                                    c.errors.fetch_add(1, Ordering::Relaxed);
                                }
                                std::thread::sleep(Duration::from_micros(200));
                                continue;
                            }
                        };
                        buf.truth.clone_from(cam.truth());
                        if let Some(d) = delay {
                            std::thread::sleep(d);
                        }
                        h.publish(buf);
                        c.delivered.fetch_add(1, Ordering::Relaxed);
                        frames += 1;
                        if frames == warm_up_frames {
                            set_role(Role::Hot);
                        }
                    }
                    set_role(Role::Other);
                })
                .map_err(|e| AppError::Internal(format!("cannot start a camera thread: {e}")))?;
            handoffs.push(handoff);
            counters.push(count);
            threads.push(thread);
        }
        Ok(Self {
            handoffs,
            counters,
            threads,
            stop,
        })
    }

    pub fn len(&self) -> usize {
        self.handoffs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.handoffs.is_empty()
    }

    /// Camera `slot`'s frame for which `this_set` says yes, waiting at most until
    /// `deadline`. Frames it says no to (an older pulse's) are dropped; `late` counts them.
    pub fn collect(
        &self,
        slot: usize,
        deadline: Instant,
        mut this_set: impl FnMut(&FrameMeta) -> bool,
        late: &mut u64,
    ) -> Collected {
        let Some(h) = self.handoffs.get(slot) else {
            return Collected::Missing;
        };
        loop {
            let wait = deadline.saturating_duration_since(Instant::now());
            let Some(buf) = h.take(wait) else {
                return Collected::Missing;
            };
            if this_set(&buf.meta) {
                return Collected::Frame(buf);
            }
            *late += 1;
            h.release(buf);
            if Instant::now() >= deadline {
                return Collected::Missing;
            }
        }
    }

    /// Gives a buffer back to its camera.
    pub fn release(&self, slot: usize, buf: Box<CameraBuf>) {
        if let Some(h) = self.handoffs.get(slot) {
            h.release(buf);
        }
    }

    /// Frames a camera's hand-off dropped because the capture thread was behind.
    pub fn dropped(&self, slot: usize) -> u64 {
        self.handoffs
            .get(slot)
            .map_or(0, |h| h.counters.dropped_oldest.load(Ordering::Relaxed))
    }
}

impl Drop for CameraThreads {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for h in &self.handoffs {
            h.close();
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
