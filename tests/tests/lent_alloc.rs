//! A D415's frames reach the pipeline without an allocation: a scripted D415 (the V4L2
//! adapter's `D415Camera` over `FakeStream`s, lending its buffers as it does from the
//! driver's mmap ring) streams through the camera thread and the hand-off to this thread,
//! which reads every frame's pixels and gives the buffers back, with the binary's counting
//! allocator (`democap::alloc::CountingAllocator`). After the warm-up, the camera thread
//! and this reader make no allocation. What this cannot show: the kernel side (QBUF/DQBUF
//! on a real node allocate nothing in user space; `tests/v4l2_node.rs` streams a real node).

#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use democap::capture::{CameraThreads, Collected};
use democap::hot::{CountingAllocator, HOT_ALLOCATIONS, Role, set_role};
use democap_board::v4l2::scripted_camera;
use democap_core::frame::{FrameSize, Intrinsics};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn lent_d415_frames_cross_to_the_pipeline_without_an_allocation() {
    let intrinsics = Intrinsics {
        size: FrameSize::new(160, 120).unwrap(),
        fx: 100.0,
        fy: 100.0,
        ppx: 80.0,
        ppy: 60.0,
    };
    // 600 frames, one every 2 ms; the camera thread counts as hot after 100.
    let cam = scripted_camera(0, intrinsics, 0, 600, Some(Duration::from_millis(2)));
    let (cams, _rejoin) = CameraThreads::start(vec![cam], &[], 100).unwrap();
    let (mut read, mut counted_from, mut sum) = (0u64, None, 0u64);
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(20) {
        let mut late = 0;
        let Collected::Frame(buf) = cams.collect(
            0,
            Instant::now() + Duration::from_millis(200),
            |_| true,
            &mut late,
        ) else {
            continue;
        };
        let fc = buf.meta.frame_counter;
        if counted_from.is_none() && fc >= 150 {
            // Both sides warm: count from here, this thread too.
            set_role(Role::Hot);
            counted_from = Some((fc, HOT_ALLOCATIONS.load(Ordering::Relaxed)));
        }
        assert!(buf.lent.is_some());
        sum += u64::from(buf.ir_pixels()[0]) + u64::from(buf.depth_pixels()[0]);
        read += 1;
        cams.release(0, buf);
        if fc >= 450 {
            break;
        }
    }
    let after = HOT_ALLOCATIONS.load(Ordering::Relaxed);
    set_role(Role::Other);
    let (from, before) = counted_from.unwrap();
    println!(
        "read {read} frames; counted from frame {from}: {} allocations (pixel sum {sum})",
        after - before
    );
    assert!(read >= 300, "read {read} frames");
    assert_eq!(
        after - before,
        0,
        "allocations on the camera thread or the reader"
    );
    drop(cams);
}
