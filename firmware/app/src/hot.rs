//! The hot loop's parts that are not the core's: the bounded hand-off between the capture and
//! solve threads, the solve stage (model -> markers, joints, orientations, confidences), and
//! the allocation probe that proves the loop allocation-free (`crate::alloc`).
//!
//! Threads: `democap-capture` (trigger, cameras, frame grouping, detect, fuse, T_N, render)
//! hands a [`Job`] to `democap-solve` (inference, inverse T_N, orientations, encode, send)
//! through a [`Handoff`] of fixed capacity with a drop-oldest policy: when the solver falls
//! behind, the oldest waiting frame set is dropped and counted, the newest always gets in, and
//! neither side ever waits on the other for more than the consumer's poll interval. A
//! `--lockstep` run (simulated rig) waits for a free box instead ([`Handoff::acquire_waiting`]),
//! so that every frame set is solved, in order, whatever the machine's speed.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use democap_core::body::{JOINT_COUNT, KEYPOINT_COUNT, MARKER_COUNT, SCORED_JOINTS};
use democap_core::fuse::{CloudPoint, MAX_CLOUD_POINTS};
use democap_core::normalize::Normalization;
use democap_core::pipeline::{CloudPipeline, FrameSetStats};
use democap_core::refine::{MAX_CAMERAS, RefineStats, Refiner};
use democap_core::render::{VIEW_COUNT, VIEW_PIXELS};
use democap_core::wire::{JointSample, MarkerSample, PoseFrame};
use democap_model::{ModelError, PoseModel, ViewPair};
use democap_sim::placement::skeleton_joint_orientations;
use glam::Vec3;

pub use crate::alloc::{
    CountingAllocator, HOT_ALLOCATIONS, MODEL_ALLOCATIONS, POOL_ALLOCATIONS, POOL_CARVED_BYTES,
    Role, set_role, with_role,
};

/// Drop and hand-off counters of a [`Handoff`].
#[derive(Debug, Default)]
pub struct HandoffCounters {
    pub pushed: AtomicU64,
    /// Frame sets dropped because the consumer was behind (drop-oldest).
    pub dropped_oldest: AtomicU64,
    pub popped: AtomicU64,
}

struct Slots<T> {
    ready: VecDeque<Box<T>>,
    free: Vec<Box<T>>,
    closed: bool,
}

/// A bounded single-producer/single-consumer hand-off of preallocated boxes with a
/// drop-oldest policy. `capacity` boxes are allocated up front; pushing and popping move
/// boxes between two preallocated queues and never allocate.
pub struct Handoff<T> {
    slots: Mutex<Slots<T>>,
    ready: Condvar,
    /// Signalled when the consumer gives a box back (for [`Handoff::acquire_waiting`]).
    freed: Condvar,
    pub counters: HandoffCounters,
}

impl<T> std::fmt::Debug for Handoff<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Handoff")
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

impl<T> Handoff<T> {
    /// `capacity` boxes made by `make` (at least 2: one being filled, one waiting).
    pub fn new(capacity: usize, mut make: impl FnMut() -> Box<T>) -> Self {
        let capacity = capacity.max(2);
        let free: Vec<Box<T>> = (0..capacity).map(|_| make()).collect();
        Self {
            slots: Mutex::new(Slots {
                ready: VecDeque::with_capacity(capacity),
                free,
                closed: false,
            }),
            ready: Condvar::new(),
            freed: Condvar::new(),
            counters: HandoffCounters::default(),
        }
    }

    /// A box to fill: a free one, or the oldest waiting one (dropped and counted).
    pub fn acquire(&self) -> Option<Box<T>> {
        let mut s = self.slots.lock().ok()?;
        if let Some(b) = s.free.pop() {
            return Some(b);
        }
        let b = s.ready.pop_front()?;
        self.counters.dropped_oldest.fetch_add(1, Ordering::Relaxed);
        Some(b)
    }

    /// A free box, waiting at most `timeout` for the consumer to give one back: never drops
    /// a waiting box (`--lockstep`). `None` on timeout or once closed.
    pub fn acquire_waiting(&self, timeout: Duration) -> Option<Box<T>> {
        let deadline = Instant::now() + timeout;
        let mut s = self.slots.lock().ok()?;
        loop {
            if let Some(b) = s.free.pop() {
                return Some(b);
            }
            if s.closed {
                return None;
            }
            let left = deadline.checked_duration_since(Instant::now())?;
            let (guard, _) = self.freed.wait_timeout(s, left).ok()?;
            s = guard;
        }
    }

    /// Publishes a filled box.
    pub fn publish(&self, b: Box<T>) {
        if let Ok(mut s) = self.slots.lock() {
            s.ready.push_back(b);
            self.counters.pushed.fetch_add(1, Ordering::Relaxed);
            self.ready.notify_one();
        }
    }

    /// The oldest waiting box, waiting at most `timeout`; `None` on timeout or when closed and
    /// drained.
    pub fn take(&self, timeout: Duration) -> Option<Box<T>> {
        let mut s = self.slots.lock().ok()?;
        loop {
            if let Some(b) = s.ready.pop_front() {
                self.counters.popped.fetch_add(1, Ordering::Relaxed);
                return Some(b);
            }
            if s.closed {
                return None;
            }
            let (guard, result) = self.ready.wait_timeout(s, timeout).ok()?;
            s = guard;
            if result.timed_out() && s.ready.is_empty() {
                return None;
            }
        }
    }

    /// Returns a consumed box to the free list.
    pub fn release(&self, b: Box<T>) {
        if let Ok(mut s) = self.slots.lock() {
            s.free.push(b);
            self.freed.notify_one();
        }
    }

    /// No more boxes will be published; `take` returns `None` once drained.
    pub fn close(&self) {
        if let Ok(mut s) = self.slots.lock() {
            s.closed = true;
            self.ready.notify_all();
            self.freed.notify_all();
        }
    }

    pub fn is_closed(&self) -> bool {
        self.slots.lock().map_or(true, |s| s.closed)
    }
}

/// One frame set on its way from the capture thread to the solve thread.
#[derive(Debug)]
pub struct Job {
    pub sequence: u32,
    pub flags: u16,
    pub stats: FrameSetStats,
    pub normalization: Option<Normalization>,
    pub views: [f32; VIEW_COUNT * VIEW_PIXELS],
    pub cloud: heapless::Vec<CloudPoint, MAX_CLOUD_POINTS>,
    /// Per camera id, the centre of each camera of this set (world mm): the cloud's rays.
    pub camera_centres_world_mm: [Option<Vec3>; MAX_CAMERAS],
    /// The frame with cameras and stamps filled in by the capture thread.
    pub frame: PoseFrame,
    /// Simulator truth for the status line's accuracy figures (NaN on a real rig).
    pub truth_markers_mm: [Vec3; MARKER_COUNT],
    pub truth_joints_mm: [Vec3; JOINT_COUNT],
    pub has_truth: bool,
}

impl Job {
    /// The pipeline's T_N, views and raw cloud of the frame set it just processed.
    pub fn take_cloud(&mut self, pipe: &CloudPipeline) {
        self.normalization = pipe.normalization().copied();
        self.views.copy_from_slice(pipe.views().as_slice());
        self.cloud.clear();
        for p in pipe.cloud().points() {
            let _ = self.cloud.push(*p);
        }
        self.camera_centres_world_mm = *pipe.camera_centres_world_mm();
    }

    pub fn boxed() -> Box<Self> {
        Box::new(Self {
            sequence: 0,
            flags: 0,
            stats: FrameSetStats::default(),
            normalization: None,
            views: [0.0; VIEW_COUNT * VIEW_PIXELS],
            cloud: heapless::Vec::new(),
            camera_centres_world_mm: [None; MAX_CAMERAS],
            frame: PoseFrame::new(0),
            truth_markers_mm: [Vec3::NAN; MARKER_COUNT],
            truth_joints_mm: [Vec3::NAN; JOINT_COUNT],
            has_truth: false,
        })
    }
}

/// A marker is reported as observed (its camera mask set) when a raw cloud point lies within
/// this distance of the model's estimate, mm.
pub const OBSERVED_GATE_MM: f32 = 50.0;

/// The model and its output buffers.
#[derive(Debug)]
pub struct Solver {
    pub model: PoseModel,
    /// The model's two view branches on two threads, when configured: runs instead of
    /// `model` (same results, `model/tests/tract_check.rs`).
    pub pair: Option<ViewPair>,
    /// A simulated fault: every this-many-th call fails (`--sim-fault model:fail-every=K`).
    pub fail_every: Option<u64>,
    /// The refinement of the model's markers and joints with the cameras' rays
    /// (`democap_core::refine`), set by `run` from the settings; `None` sends the model's
    /// output as it is.
    pub refiner: Option<Box<Refiner>>,
    /// What the last refinement did.
    pub last_refine: RefineStats,
    /// The mean of the last solved set's joint confidences, 0..1 (with the refinement: the
    /// mean chance a joint is within 50 mm; without it, the network's heatmap peaks).
    pub last_joint_confidence: f32,
    /// The sequence number of the last frame set refined.
    last_refined: Option<u32>,
    calls: u64,
    keypoints: [[f32; 3]; KEYPOINT_COUNT],
    confidence: [f32; KEYPOINT_COUNT],
    markers: [Vec3; MARKER_COUNT],
    joints: [Vec3; JOINT_COUNT],
}

impl Solver {
    pub fn new(model: PoseModel) -> Self {
        Self {
            model,
            pair: None,
            fail_every: None,
            refiner: None,
            last_refine: RefineStats::default(),
            last_joint_confidence: 0.0,
            last_refined: None,
            calls: 0,
            keypoints: [[0.0; 3]; KEYPOINT_COUNT],
            confidence: [0.0; KEYPOINT_COUNT],
            markers: [Vec3::ZERO; MARKER_COUNT],
            joints: [Vec3::ZERO; JOINT_COUNT],
        }
    }

    /// Runs the model on the job's views and fills the job's frame with labelled markers and
    /// joints (world mm, orientations, confidences 0..255: with the refinement, the chance
    /// each is within 50 mm of where it is sent, from what placed it (`Refiner::
    /// joint_confidence`); without it, the network's heatmap peak).
    pub fn solve(&mut self, job: &mut Job) -> Result<(), ModelError> {
        self.calls += 1;
        if self
            .fail_every
            .is_some_and(|k| self.calls.is_multiple_of(k))
        {
            return Err(ModelError::Run {
                path: std::path::PathBuf::from("(simulated fault)"),
                detail: "model:fail-every".into(),
            });
        }
        set_role(Role::Model);
        let r = match &mut self.pair {
            Some(pair) => pair.infer(&job.views, &mut self.keypoints, &mut self.confidence),
            None => self
                .model
                .infer(&job.views, &mut self.keypoints, &mut self.confidence),
        };
        set_role(Role::Hot);
        r?;
        let Some(n) = job.normalization else {
            return Ok(());
        };
        for (i, kp) in self.keypoints.iter().enumerate() {
            let p = n.denormalize(Vec3::from_array(*kp));
            if i < MARKER_COUNT {
                self.markers[i] = p;
            } else {
                self.joints[i - MARKER_COUNT] = p;
            }
        }
        self.last_refine = RefineStats::default();
        if let Some(r) = self.refiner.as_mut() {
            // Tracking carries labels over only from the frame set right before this one.
            let follows = self.last_refined == Some(job.sequence.wrapping_sub(1));
            self.last_refine = r.refine(
                &job.cloud,
                &job.camera_centres_world_mm,
                &mut self.markers,
                &mut self.joints,
                follows,
            );
            self.last_refined = Some(job.sequence);
            for (i, c) in self.confidence.iter_mut().enumerate() {
                *c = if i < MARKER_COUNT {
                    r.marker_confidence(i)
                } else {
                    r.joint_confidence(i - MARKER_COUNT)
                };
            }
        }
        self.last_joint_confidence =
            self.confidence[MARKER_COUNT..].iter().sum::<f32>() / JOINT_COUNT as f32;
        let q = skeleton_joint_orientations(&self.joints);
        let frame = &mut job.frame;
        frame.markers.clear();
        frame.joints.clear();
        let conf = |c: f32| (c.clamp(0.0, 1.0) * 255.0).round() as u8;
        for (i, m) in self.markers.iter().enumerate() {
            let measured = self.refiner.as_ref().and_then(|r| r.measured_by(i));
            // A marker placed by two cameras' rays names those cameras, one placed on one
            // camera's ray by tracking that camera; any other, the cameras of the nearest
            // raw point within the gate.
            let mask = measured.unwrap_or_else(|| {
                let mut mask = 0u8;
                let mut best = OBSERVED_GATE_MM * OBSERVED_GATE_MM;
                for p in &job.cloud {
                    let d = p.position_world_mm.distance_squared(*m);
                    if d < best {
                        best = d;
                        mask = p.camera_mask;
                    }
                }
                mask
            });
            let _ = frame.markers.push(MarkerSample {
                label: i as u8,
                position_mm: m.to_array(),
                confidence: conf(self.confidence[i]),
                camera_mask: mask,
            });
        }
        for (i, (p, q)) in self.joints.iter().zip(q.iter()).enumerate() {
            let s = |v: f32| (v.clamp(-1.0, 1.0) * 32767.0).round() as i16;
            let _ = frame.joints.push(JointSample {
                joint: i as u8,
                position_mm: p.to_array(),
                orientation_xyzw_i16: [s(q.x), s(q.y), s(q.z), s(q.w)],
                confidence: conf(self.confidence[MARKER_COUNT + i]),
            });
        }
        Ok(())
    }

    /// The last solved set against the job's truth (`None` without truth): the mean marker
    /// error, and the scored joints' (democap-eval's MPJPE of one sample) with how many
    /// are within 50 mm (its PCK3D@50).
    pub fn truth_errors(&self, job: &Job) -> Option<TruthErrors> {
        if !job.has_truth {
            return None;
        }
        let markers = self
            .markers
            .iter()
            .zip(&job.truth_markers_mm)
            .map(|(p, t)| p.distance(*t))
            .sum::<f32>()
            / MARKER_COUNT as f32;
        let (mut joints, mut within) = (0.0f32, 0u32);
        for j in SCORED_JOINTS {
            let e = self.joints[j].distance(job.truth_joints_mm[j]);
            joints += e;
            within += u32::from(e <= PCK_THRESHOLD_MM);
        }
        Some(TruthErrors {
            marker_mm: markers,
            joint_mm: joints / SCORED_JOINTS.len() as f32,
            joints_within_50mm: within,
        })
    }
}

/// DeMoCap's PCK3D threshold, mm.
pub const PCK_THRESHOLD_MM: f32 = 50.0;

/// One solved set against the simulator's truth ([`Solver::truth_errors`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthErrors {
    pub marker_mm: f32,
    /// The mean over the 17 scored joints (`democap_core::body::SCORED_JOINTS`).
    pub joint_mm: f32,
    /// Of those 17, the ones within [`PCK_THRESHOLD_MM`].
    pub joints_within_50mm: u32,
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use std::sync::Arc;

    #[test]
    fn waiting_for_a_free_box_drops_nothing_and_returns_when_the_consumer_gives_one_back() {
        let h = Arc::new(Handoff::new(2, || Box::new(0u32)));
        for k in 1..=2 {
            let mut b = h.acquire_waiting(Duration::from_millis(10)).unwrap();
            *b = k;
            h.publish(b);
        }
        // Both boxes wait for the consumer: no free one within the timeout, none dropped.
        assert!(h.acquire_waiting(Duration::from_millis(30)).is_none());
        assert_eq!(h.counters.dropped_oldest.load(Ordering::Relaxed), 0);
        let consumer = {
            let h = h.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(20));
                let b = h.take(Duration::from_secs(1)).unwrap();
                let first = *b;
                h.release(b);
                first
            })
        };
        let b = h.acquire_waiting(Duration::from_secs(5)).unwrap();
        // The oldest was consumed, in order; the newer one still waits.
        assert_eq!(consumer.join().unwrap(), 1);
        let second = h.take(Duration::from_millis(10)).unwrap();
        assert_eq!(*second, 2);
        assert_eq!(h.counters.dropped_oldest.load(Ordering::Relaxed), 0);
        h.release(second);
        h.release(b);
        // The drop-oldest acquire, for contrast, takes a waiting box when none is free.
        let (a, c) = (h.acquire().unwrap(), h.acquire().unwrap());
        h.publish(a);
        h.publish(c);
        let _ = h.acquire().unwrap();
        assert_eq!(h.counters.dropped_oldest.load(Ordering::Relaxed), 1);
        h.close();
        assert!(h.acquire_waiting(Duration::from_secs(1)).is_none());
    }
}
