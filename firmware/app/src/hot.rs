//! The hot loop's parts that are not the core's: the bounded hand-off between the capture and
//! solve threads, the solve stage (model -> markers, joints, orientations, confidences), and
//! the allocation probe that proves the loop allocation-free.
//!
//! Threads: `democap-capture` (trigger, cameras, frame grouping, detect, fuse, T_N, render)
//! hands a [`Job`] to `democap-solve` (inference, inverse T_N, orientations, encode, send)
//! through a [`Handoff`] of fixed capacity with a drop-oldest policy: when the solver falls
//! behind, the oldest waiting frame set is dropped and counted, the newest always gets in, and
//! neither side ever waits on the other for more than the consumer's poll interval.

use std::cell::Cell;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::Duration;

use democap_core::body::{JOINT_COUNT, KEYPOINT_COUNT, MARKER_COUNT};
use democap_core::fuse::{CloudPoint, MAX_CLOUD_POINTS};
use democap_core::normalize::Normalization;
use democap_core::pipeline::FrameSetStats;
use democap_core::render::{VIEW_COUNT, VIEW_PIXELS};
use democap_core::wire::{JointSample, MarkerSample, PoseFrame};
use democap_model::{ModelError, PoseModel};
use democap_sim::placement::joint_orientations;
use glam::Vec3;

/// Who is running on a thread, for the allocation probe.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Role {
    /// Not part of the hot loop (start-up, status, HTTP, the test harness).
    Other = 0,
    /// A hot-loop thread after its warm-up.
    Hot = 1,
    /// A hot-loop thread inside the model call.
    Model = 2,
}

thread_local! {
    static ROLE: Cell<u8> = const { Cell::new(0) };
}

/// Allocations counted by [`CountingAllocator`] on hot threads outside / inside the model.
pub static HOT_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
pub static MODEL_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

pub fn set_role(role: Role) {
    let _ = ROLE.try_with(|r| r.set(role as u8));
}

fn role() -> u8 {
    ROLE.try_with(Cell::get).unwrap_or(0)
}

/// Runs `f` with this thread's role set to `role`, then restores the previous role.
pub fn with_role<R>(role: Role, f: impl FnOnce() -> R) -> R {
    let before = ROLE.try_with(Cell::get).unwrap_or(0);
    let _ = ROLE.try_with(|r| r.set(role as u8));
    let out = f();
    let _ = ROLE.try_with(|r| r.set(before));
    out
}

/// A global allocator that counts allocations by [`Role`]. The binary does not install it;
/// the allocation tests do (`#[global_allocator] static A: CountingAllocator = ...`).
#[derive(Debug)]
pub struct CountingAllocator;

#[allow(
    unsafe_code,
    reason = "a GlobalAlloc implementation is unsafe by definition"
)]
// SAFETY: every call is forwarded unchanged to the system allocator; the counting touches
// only atomics and a const-initialized thread-local Cell (no allocation, no destructor).
unsafe impl std::alloc::GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        count();
        // SAFETY: forwarded with the caller's layout.
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        // SAFETY: ptr came from System.alloc/realloc with this layout.
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        count();
        // SAFETY: forwarded with the caller's layout.
        unsafe { std::alloc::System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: forwarded unchanged.
        unsafe { std::alloc::System.realloc(ptr, layout, new_size) }
    }
}

fn count() {
    match role() {
        1 => {
            HOT_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        2 => {
            MODEL_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        _ => {}
    }
}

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
        }
    }

    /// No more boxes will be published; `take` returns `None` once drained.
    pub fn close(&self) {
        if let Ok(mut s) = self.slots.lock() {
            s.closed = true;
            self.ready.notify_all();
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
    /// The frame with cameras and stamps filled in by the capture thread.
    pub frame: PoseFrame,
    /// Simulator truth for the status line's accuracy figures (NaN on a real rig).
    pub truth_markers_mm: [Vec3; MARKER_COUNT],
    pub truth_joints_mm: [Vec3; JOINT_COUNT],
    pub has_truth: bool,
}

impl Job {
    pub fn boxed() -> Box<Self> {
        Box::new(Self {
            sequence: 0,
            flags: 0,
            stats: FrameSetStats::default(),
            normalization: None,
            views: [0.0; VIEW_COUNT * VIEW_PIXELS],
            cloud: heapless::Vec::new(),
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
    keypoints: [[f32; 3]; KEYPOINT_COUNT],
    confidence: [f32; KEYPOINT_COUNT],
    markers: [Vec3; MARKER_COUNT],
    joints: [Vec3; JOINT_COUNT],
}

impl Solver {
    pub fn new(model: PoseModel) -> Self {
        Self {
            model,
            keypoints: [[0.0; 3]; KEYPOINT_COUNT],
            confidence: [0.0; KEYPOINT_COUNT],
            markers: [Vec3::ZERO; MARKER_COUNT],
            joints: [Vec3::ZERO; JOINT_COUNT],
        }
    }

    /// Runs the model on the job's views and fills the job's frame with labelled markers and
    /// joints (world mm, orientations, confidences 0..255).
    pub fn solve(&mut self, job: &mut Job) -> Result<(), ModelError> {
        set_role(Role::Model);
        let r = self
            .model
            .infer(&job.views, &mut self.keypoints, &mut self.confidence);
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
        let q = joint_orientations(&self.joints, &self.markers);
        let frame = &mut job.frame;
        frame.markers.clear();
        frame.joints.clear();
        let conf = |c: f32| (c.clamp(0.0, 1.0) * 255.0).round() as u8;
        for (i, m) in self.markers.iter().enumerate() {
            let mut mask = 0u8;
            let mut best = OBSERVED_GATE_MM * OBSERVED_GATE_MM;
            for p in &job.cloud {
                let d = p.position_world_mm.distance_squared(*m);
                if d < best {
                    best = d;
                    mask = p.camera_mask;
                }
            }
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

    /// Mean marker and joint error against the job's truth, mm (NaN without truth).
    pub fn truth_errors_mm(&self, job: &Job) -> (f32, f32) {
        if !job.has_truth {
            return (f32::NAN, f32::NAN);
        }
        let mean = |a: &[Vec3], b: &[Vec3]| {
            a.iter().zip(b).map(|(p, t)| p.distance(*t)).sum::<f32>() / a.len() as f32
        };
        (
            mean(&self.markers, &job.truth_markers_mm),
            mean(&self.joints, &job.truth_joints_mm),
        )
    }
}
