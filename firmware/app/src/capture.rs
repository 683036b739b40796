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
//! A camera that reports itself gone (`ErrorKind::Disconnected`: unplugged, its node
//! vanished) is marked lost: its thread drops it and waits for a replacement on its slot's
//! rejoin channel (returned by [`CameraThreads::start`]), where whoever brings the camera back
//! (the device manager on a real box, the simulated unplug fault here) sends it once it is
//! configured again. While a camera is lost the assembly does not wait for it; the sets go
//! on without it, flagged incomplete.
//!
//! The simulated rig can be given faults to exercise this (`--sim-fault`):
//! `camN:late=MS` delays every frame of camera N by MS milliseconds, `camN:stall@K` stops
//! camera N after K frames, `camN:unplug@K+MS` unplugs camera N after K frames and plugs it
//! back MS milliseconds later (through the rejoin channel), and `model:fail-every=K` makes
//! every K-th model call fail (the solve thread flags that frame `FLAG_NOT_SOLVED`, counts it
//! and goes on).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use democap_board::v4l2::LentFrame;
use democap_core::ports::{CameraSource, Error as _, ErrorKind, FrameMeta};
use democap_sim::CameraTruth;
use democap_sim::SimCamera;

/// A camera the capture threads can run: any [`CameraSource`] that can move to its own
/// thread, with the simulator's truth when it has one.
pub trait Camera: CameraSource + Send + 'static {
    /// The simulator's truth of the frame `next_frame` returned last.
    fn truth(&self) -> Option<&CameraTruth> {
        None
    }

    /// The next frame with its driver buffers lent for as long as the pipeline holds them
    /// (no copy); `None`: this camera's frames are copied from `next_frame`.
    fn next_lent(&mut self) -> Option<Result<LentFrame, Self::Error>> {
        None
    }

    /// Gives back a lent frame's buffers (to the driver).
    fn give_back(&mut self, _frame: LentFrame) {}
}

impl Camera for SimCamera {
    fn truth(&self) -> Option<&CameraTruth> {
        Some(SimCamera::truth(self))
    }
}

impl<S: democap_board::v4l2::FrameStream + 'static> Camera for democap_board::v4l2::D415Camera<S> {
    fn next_lent(&mut self) -> Option<Result<LentFrame, Self::Error>> {
        Some(democap_board::v4l2::D415Camera::next_lent(self))
    }

    fn give_back(&mut self, frame: LentFrame) {
        // A stream that failed to take it back is gone: the camera is lost on its next frame.
        let _ = democap_board::v4l2::D415Camera::give_back(self, frame);
    }
}

use crate::AppError;
use crate::alloc::{Role, set_role};
use crate::hot::Handoff;

/// Buffers per camera hand-off.
const CAMERA_BUFFERS: usize = 3;

/// One camera frame off its capture thread: copied into `ir` and `depth` (the simulated
/// cameras), or lent straight from the driver's buffers (`lent`, a D415: no copy; the
/// buffers go back to the driver when the camera thread reuses this hand-off buffer, after
/// the pipeline released it or it was dropped as the oldest).
#[derive(Debug)]
pub struct CameraBuf {
    pub meta: FrameMeta,
    pub ir: Vec<u8>,
    pub depth: Vec<u16>,
    pub lent: Option<LentFrame>,
    pub depth_units_mm: f32,
    /// The simulator's truth for this frame.
    pub truth: CameraTruth,
}

impl CameraBuf {
    /// The IR pixels, wherever they are.
    pub fn ir_pixels(&self) -> &[u8] {
        match &self.lent {
            Some(l) => l.ir(),
            None => &self.ir,
        }
    }

    /// The depth pixels, wherever they are.
    pub fn depth_pixels(&self) -> &[u16] {
        match &self.lent {
            Some(l) => l.depth(),
            None => &self.depth,
        }
    }
}

/// A simulated fault of one camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// Every frame reaches the host this much later.
    Late { slot: usize, delay: Duration },
    /// The camera delivers this many frames, then nothing.
    Stall { slot: usize, after_frames: u64 },
    /// The camera is unplugged after this many frames and plugged back after `gone`.
    Unplug {
        slot: usize,
        after_frames: u64,
        gone: Duration,
    },
    /// Every `every`-th model call fails.
    ModelFail { every: u64 },
}

impl Fault {
    /// `camN:late=MS`, `camN:stall@K`, `camN:unplug@K+MS` or `model:fail-every=K`.
    pub fn parse(text: &str) -> Result<Self, AppError> {
        let bad = |why: &str| {
            AppError::Config(format!(
                "--sim-fault {text:?}: {why} (expected camN:late=MS, camN:stall@FRAMES, camN:unplug@FRAMES+MS or model:fail-every=K)"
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
        } else if let Some(spec) = what.strip_prefix("unplug@") {
            let (k, ms) = spec
                .split_once('+')
                .ok_or_else(|| bad("unplug@ takes FRAMES+MS"))?;
            let after_frames = k.parse().map_err(|_| bad("unplug@ takes a frame count"))?;
            let ms: u64 = ms
                .parse()
                .ok()
                .filter(|m| *m <= 600_000)
                .ok_or_else(|| bad("unplug@K+MS takes milliseconds, 0 to 600000"))?;
            Ok(Self::Unplug {
                slot,
                after_frames,
                gone: Duration::from_millis(ms),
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
            Self::Late { slot, .. } | Self::Stall { slot, .. } | Self::Unplug { slot, .. } => {
                Some(*slot)
            }
            Self::ModelFail { .. } => None,
        }
    }
}

/// Counters of one camera's capture.
#[derive(Debug, Default)]
pub struct CameraCounters {
    pub delivered: AtomicU64,
    pub errors: AtomicU64,
    /// The camera is gone and its thread waits for it to rejoin.
    pub lost: AtomicBool,
    pub losses: AtomicU64,
    pub rejoins: AtomicU64,
    /// Why it was lost last (said in the log and the status).
    pub last_loss: Mutex<String>,
}

impl CameraCounters {
    fn lose(&self, why: String) {
        if let Ok(mut l) = self.last_loss.lock() {
            *l = why;
        }
        self.losses.fetch_add(1, Ordering::Relaxed);
        self.lost.store(true, Ordering::Release);
    }

    /// Why the camera was lost last.
    pub fn loss_reason(&self) -> String {
        self.last_loss.lock().map(|l| l.clone()).unwrap_or_default()
    }
}

/// The camera threads and their hand-offs. The same for every kind of camera: what is
/// specific to one (its rejoin channel) is handed back by [`CameraThreads::start`].
#[derive(Debug)]
pub struct CameraThreads {
    handoffs: Vec<Arc<Handoff<CameraBuf>>>,
    pub counters: Vec<Arc<CameraCounters>>,
    threads: Vec<std::thread::JoinHandle<()>>,
    stop: Arc<AtomicBool>,
}

/// Where a replacement for each camera slot is sent once it is back and configured.
pub type Rejoin<C> = Vec<Sender<C>>;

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
    /// `warm_up_frames` frames. Returns the threads and each slot's rejoin channel.
    pub fn start<C: Camera>(
        cameras: Vec<C>,
        faults: &[Fault],
        warm_up_frames: u64,
    ) -> Result<(Self, Rejoin<C>), AppError> {
        Self::start_scheduled(cameras, faults, warm_up_frames, None)
    }

    /// [`CameraThreads::start`], each thread under `scheduling` (SCHED_FIFO when it asks
    /// for real time; memory locking is the process's, not repeated here).
    pub fn start_scheduled<C: Camera>(
        cameras: Vec<C>,
        faults: &[Fault],
        warm_up_frames: u64,
        scheduling: Option<crate::config::Scheduling>,
    ) -> Result<(Self, Rejoin<C>), AppError> {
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
        let mut rejoin = Vec::new();
        for (slot, cam) in cameras.into_iter().enumerate() {
            let pixels = cam.intrinsics().size.pixel_count();
            let handoff = Arc::new(Handoff::new(CAMERA_BUFFERS, || {
                Box::new(CameraBuf {
                    meta: FrameMeta::default(),
                    ir: vec![0; pixels],
                    depth: vec![0; pixels],
                    lent: None,
                    depth_units_mm: 1.0,
                    truth: CameraTruth::default(),
                })
            }));
            let count = Arc::new(CameraCounters::default());
            let (tx, rx) = channel::<C>();
            let faults = SlotFaults::of(faults, slot, tx.clone());
            let (h, c, stop) = (handoff.clone(), count.clone(), stop.clone());
            let name = format!("democap-cam{slot}");
            let sched = scheduling.map(|s| crate::config::Scheduling {
                lock_memory: false,
                ..s
            });
            let thread = std::thread::Builder::new()
                .name(name.clone())
                .spawn(move || {
                    if let Some(s) = sched {
                        crate::run::apply_scheduling(&s, &name);
                    }
                    camera_loop(cam, &h, &c, &stop, &rx, &faults, warm_up_frames);
                    set_role(Role::Other);
                })
                .map_err(|e| AppError::Internal(format!("cannot start a camera thread: {e}")))?;
            handoffs.push(handoff);
            counters.push(count);
            threads.push(thread);
            rejoin.push(tx);
        }
        Ok((
            Self {
                handoffs,
                counters,
                threads,
                stop,
            },
            rejoin,
        ))
    }

    /// Camera `slot` is gone and waits to rejoin.
    pub fn is_lost(&self, slot: usize) -> bool {
        self.counters
            .get(slot)
            .is_some_and(|c| c.lost.load(Ordering::Acquire))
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
        // A lost camera is not waited for.
        if self.is_lost(slot) {
            return Collected::Missing;
        }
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

/// One camera slot's simulated faults.
struct SlotFaults<C> {
    delay: Option<Duration>,
    stall: Option<u64>,
    unplug: Option<(u64, Duration)>,
    replug: Sender<C>,
}

impl<C: Camera> SlotFaults<C> {
    fn of(faults: &[Fault], slot: usize, replug: Sender<C>) -> Self {
        let mut f = Self {
            delay: None,
            stall: None,
            unplug: None,
            replug,
        };
        for fault in faults {
            match *fault {
                Fault::Late { slot: s, delay } if s == slot => f.delay = Some(delay),
                Fault::Stall {
                    slot: s,
                    after_frames,
                } if s == slot => f.stall = Some(after_frames),
                Fault::Unplug {
                    slot: s,
                    after_frames,
                    gone,
                } if s == slot => f.unplug = Some((after_frames, gone)),
                _ => {}
            }
        }
        f
    }

    /// The simulated unplug: the camera goes to a thread that brings it back after `gone`,
    /// through the same rejoin channel a real device manager uses.
    fn unplug(&self, cam: C, gone: Duration) {
        let tx = self.replug.clone();
        let _ = std::thread::Builder::new()
            .name("democap-replug".into())
            .spawn(move || {
                std::thread::sleep(gone);
                let _ = tx.send(cam);
            });
    }
}

/// The camera's next frame in a hand-off buffer (a free one, or the oldest unread one:
/// dropped, counted): lent when the camera lends its buffers (the ones this hand-off buffer
/// held before go back to the driver), copied otherwise. `Ok(None)`: no buffer to fill, or
/// a frame of another size than the buffer's (a replacement camera in another mode).
fn fill<C: Camera>(
    live: &mut C,
    h: &Handoff<CameraBuf>,
) -> Result<Option<Box<CameraBuf>>, C::Error> {
    if let Some(next) = live.next_lent() {
        let frame = next?;
        let Some(mut buf) = h.acquire() else {
            live.give_back(frame);
            return Ok(None);
        };
        if let Some(old) = buf.lent.take() {
            live.give_back(old);
        }
        buf.meta = frame.meta;
        buf.depth_units_mm = frame.depth_units_mm;
        buf.lent = Some(frame);
        return Ok(Some(buf));
    }
    let f = live.next_frame()?;
    let Some(mut buf) = h.acquire() else {
        return Ok(None);
    };
    let (ir, depth) = (f.ir.pixels(), f.depth.pixels());
    if ir.len() != buf.ir.len() || depth.len() != buf.depth.len() {
        h.release(buf);
        return Ok(None);
    }
    buf.meta = f.meta;
    buf.ir.copy_from_slice(ir);
    buf.depth.copy_from_slice(depth);
    buf.depth_units_mm = f.depth.depth_units_mm();
    Ok(Some(buf))
}

/// One camera's thread: frames into the hand-off; on loss, waits for the camera to rejoin.
fn camera_loop<C: Camera>(
    cam: C,
    h: &Handoff<CameraBuf>,
    c: &CameraCounters,
    stop: &AtomicBool,
    rejoin: &Receiver<C>,
    faults: &SlotFaults<C>,
    warm_up_frames: u64,
) {
    let mut cam = Some(cam);
    let mut frames = 0u64;
    let mut unplugged = false;
    while !stop.load(Ordering::Relaxed) {
        if cam.is_none() {
            match rejoin.recv_timeout(Duration::from_millis(50)) {
                Ok(back) => {
                    cam = Some(back);
                    c.rejoins.fetch_add(1, Ordering::Relaxed);
                    c.lost.store(false, Ordering::Release);
                }
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => {}
            }
            continue;
        }
        if faults.stall.is_some_and(|k| frames >= k) {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        }
        if let Some((k, gone)) = faults.unplug
            && !unplugged
            && frames >= k
            && let Some(gone_cam) = cam.take()
        {
            unplugged = true;
            c.lose("unplugged (simulated)".into());
            faults.unplug(gone_cam, gone);
            continue;
        }
        let Some(live) = cam.as_mut() else {
            continue;
        };
        let filled = match fill(live, h) {
            Ok(Some(buf)) => buf,
            // No buffer (a poisoned hand-off) or a frame of another size: counted.
            Ok(None) => {
                c.errors.fetch_add(1, Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
            Err(e) => {
                match e.kind() {
                    // No pulse yet, nothing in time: try again.
                    ErrorKind::Timeout => {}
                    ErrorKind::Disconnected => {
                        c.lose(e.to_string());
                        cam = None;
                    }
                    _ => {
                        c.errors.fetch_add(1, Ordering::Relaxed);
                    }
                }
                std::thread::sleep(Duration::from_micros(200));
                continue;
            }
        };
        let mut buf = filled;
        // A real camera has no truth: the buffer keeps its default (empty) one.
        if let Some(t) = live.truth() {
            buf.truth.clone_from(t);
        }
        if let Some(d) = faults.delay {
            std::thread::sleep(d);
        }
        h.publish(buf);
        c.delivered.fetch_add(1, Ordering::Relaxed);
        frames += 1;
        if frames == warm_up_frames {
            set_role(Role::Hot);
        }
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
