//! The allocation proof: after warm-up, detect + fuse + normalize + render + decode over
//! 1,000 simulated frame sets (`DEMOCAP_ZERO_ALLOC_SETS` sets another count) make no heap
//! allocation. The simulated cameras render each
//! frame before the counted pipeline takes it (`capture_and_process` then only lends it);
//! their rendering is counted separately and must be allocation-free as well.
//!
//! A counting global allocator counts only on a thread while that thread has switched
//! counting on, so the test harness's own threads do not disturb the count.
#![allow(
    unsafe_code,
    reason = "a GlobalAlloc implementation is unsafe by definition"
)]
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use democap_core::body::KEYPOINT_COUNT;
use democap_core::decode::{HEATMAP_CELLS, HEATMAP_SIZE, Keypoint, decode_com3d};
use democap_core::pipeline::CameraOutcome;
use democap_core::ports::Trigger;
use democap_core::render::VIEW_COUNT;
use democap_sim::{NoiseConfig, ProceduralWalk};
use democap_tests::{pipeline, rig};

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTING.with(|c| c.get()) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f` on this thread.
fn allocations_in<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    let r = f();
    COUNTING.with(|c| c.set(false));
    (r, ALLOCATIONS.load(Ordering::Relaxed) - before)
}

/// Writes a heatmap per keypoint and view peaked at a position derived from the frame, so
/// decode sees changing data (stands in for the model's output until the model lands).
fn fill_heatmaps(heatmaps: &mut [f32], frame: usize) {
    for (i, h) in heatmaps.chunks_exact_mut(HEATMAP_CELLS).enumerate() {
        let cx = ((i * 7 + frame) % HEATMAP_SIZE) as f32;
        let cy = ((i * 3 + frame / 2) % HEATMAP_SIZE) as f32;
        for (j, v) in h.iter_mut().enumerate() {
            let dx = (j % HEATMAP_SIZE) as f32 - cx;
            let dy = (j / HEATMAP_SIZE) as f32 - cy;
            *v = 8.0 * (-(dx * dx + dy * dy) / 2.0).exp();
        }
    }
}

#[test]
fn hot_path_makes_no_allocation_after_warm_up() {
    let mut r = rig(
        NoiseConfig::default(),
        21,
        Arc::new(ProceduralWalk::new(21)),
    );
    let mut p = pipeline(&r);
    let models = r.camera_models();
    let mut heatmaps = vec![0.0f32; VIEW_COUNT * KEYPOINT_COUNT * HEATMAP_CELLS];
    let mut keypoints = [Keypoint::default(); KEYPOINT_COUNT];

    let warm_up = 20;
    // 1,000 natively (the foundation issue's count). Under qemu-aarch64 a frame set takes
    // about a second, so `tools/cross-test.sh --quick` (CI) asks for fewer.
    let counted: usize = match std::env::var("DEMOCAP_ZERO_ALLOC_SETS") {
        Ok(v) => v.parse().unwrap_or_else(|_| {
            panic!("DEMOCAP_ZERO_ALLOC_SETS={v:?} is not a count of frame sets")
        }),
        Err(_) => 1_000,
    };
    assert!(counted > 0, "DEMOCAP_ZERO_ALLOC_SETS must be at least 1");
    let (mut core_allocs, mut sim_allocs) = (0u64, 0u64);
    let mut decoded = 0usize;
    for frame in 0..(warm_up + counted) {
        let ((), sim) = allocations_in(|| {
            r.trigger.fire().unwrap();
        });
        let (_, sim_render) = allocations_in(|| {
            for cam in r.cameras.iter_mut() {
                cam.render_latest().unwrap();
            }
        });
        let (stats, core) = allocations_in(|| {
            let stats = p.capture_and_process(&mut r.cameras, &models);
            fill_heatmaps(&mut heatmaps, frame);
            if let Some(n) = p.normalization() {
                decode_com3d(&heatmaps, n, &mut keypoints).unwrap();
                decoded += 1;
            }
            stats
        });
        assert!(
            stats
                .cameras
                .iter()
                .take(4)
                .all(|c| matches!(c, CameraOutcome::Detected(_)))
        );
        if frame >= warm_up {
            core_allocs += core;
            sim_allocs += sim + sim_render;
        }
    }
    assert!(decoded >= counted, "only {decoded} frame sets had a cloud");
    assert!(keypoints.iter().all(|k| k.position_world_mm.is_finite()));
    assert_eq!(
        core_allocs, 0,
        "core stages allocated {core_allocs} times in {counted} frames"
    );
    assert_eq!(
        sim_allocs, 0,
        "simulated rig allocated {sim_allocs} times in {counted} frames"
    );
}

#[test]
fn the_counter_counts() {
    let (v, n) = allocations_in(|| vec![1u8; 10]);
    assert_eq!(v.len(), 10);
    assert!(n >= 1, "the counting allocator saw no allocation");
}
