//! What lending a D415's driver buffers saves: the copy of one 848x480 frame pair (IR Y8 +
//! depth Z16, 1.2 MB) into a hand-off buffer, which is what the simulated cameras' frames
//! cost and what a D415's frames would cost without `D415Camera::next_lent`. The lend itself
//! is two QBUF ioctls per pair on the real driver; it cannot be timed without a camera (over
//! the scripted streams it would time their test buffers' allocation, not the lending).
//!
//! `cargo bench -p democap-tests --bench handoff`. Median over repeated runs, microseconds
//! per camera frame, and the share of one core that copying would take for four cameras at
//! 90 Hz.

use std::hint::black_box;
use std::time::Instant;

const W: usize = 848;
const H: usize = 480;
const FRAMES: u32 = 64;
const REPEAT: usize = 15;

fn main() {
    let pixels = W * H;
    let ir_src: Vec<u8> = (0..pixels).map(|i| i as u8).collect();
    let depth_src: Vec<u16> = (0..pixels).map(|i| (i % 4000) as u16).collect();
    let mut ir_dst = vec![0u8; pixels];
    let mut depth_dst = vec![0u16; pixels];
    let mut runs: Vec<f64> = (0..REPEAT)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..FRAMES {
                ir_dst.copy_from_slice(black_box(&ir_src));
                depth_dst.copy_from_slice(black_box(&depth_src));
                black_box((&ir_dst, &depth_dst));
            }
            t.elapsed().as_secs_f64() * 1e6 / f64::from(FRAMES)
        })
        .collect();
    runs.sort_by(f64::total_cmp);
    let copy_us = runs[runs.len() / 2];
    println!(
        "one 848x480 frame pair (IR + depth, {:.2} MB) copied into a hand-off buffer: {copy_us:.1} us",
        (pixels * 3) as f64 / 1e6
    );
    println!(
        "four cameras at 90 Hz: {:.1} ms of copying per second, {:.1} % of one core here (what lending avoids)",
        copy_us * 4.0 * 90.0 / 1e3,
        copy_us * 4.0 * 90.0 / 1e6 * 100.0
    );
}
