//! The model pool of `democap::alloc::CountingAllocator`, on its own: blocks are served from
//! the reserved region inside the model role, reused after a free, zeroed when asked, grown
//! by realloc with their contents, returned from any thread, and the system allocator takes
//! over (counted) when the region is exhausted. One test: the pool is process-global.

#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::hint::black_box;
use std::sync::atomic::Ordering;

use democap::alloc::{
    CountingAllocator, MODEL_ALLOCATIONS, POOL_ALLOCATIONS, POOL_CARVED_BYTES, PoolError, Role,
    is_pool_block, model_pool_bytes, reserve_model_pool, with_role,
};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn the_model_pool_serves_reuses_and_falls_back() {
    // Before a pool exists, the model role goes to the system allocator and is counted.
    let misses = MODEL_ALLOCATIONS.load(Ordering::Relaxed);
    let v = with_role(Role::Model, || black_box(vec![1u8; 100]));
    assert!(!is_pool_block(v.as_ptr()));
    assert_eq!(MODEL_ALLOCATIONS.load(Ordering::Relaxed), misses + 1);
    drop(v);

    assert_eq!(reserve_model_pool(1000), Err(PoolError::BadSize(1000)));
    reserve_model_pool(1 << 20).unwrap();
    assert_eq!(reserve_model_pool(1 << 20), Err(PoolError::AlreadyReserved));
    assert_eq!(model_pool_bytes(), 1 << 20);

    // Outside the model role nothing comes from the pool.
    let outside = black_box(vec![0u8; 1000]);
    assert!(!is_pool_block(outside.as_ptr()));

    let served = POOL_ALLOCATIONS.load(Ordering::Relaxed);
    let misses = MODEL_ALLOCATIONS.load(Ordering::Relaxed);
    let mut a = with_role(Role::Model, || black_box(vec![0xffu8; 1000]));
    assert!(is_pool_block(a.as_ptr()));
    assert_eq!(a.as_ptr() as usize % 16, 0);
    let first = a.as_ptr() as usize;
    a.iter_mut().for_each(|b| *b = 0xab);
    drop(a);
    let carved = POOL_CARVED_BYTES.load(Ordering::Relaxed);

    // The same shape again: the freed block, zeroed as asked, and the pool did not grow.
    let b = with_role(Role::Model, || black_box(vec![0u8; 1000]));
    assert_eq!(b.as_ptr() as usize, first, "the freed block was not reused");
    assert!(
        b.iter().all(|x| *x == 0),
        "a zeroed allocation held old bytes"
    );
    assert_eq!(POOL_CARVED_BYTES.load(Ordering::Relaxed), carved);

    // Alignment above the size class's natural one.
    let layout = std::alloc::Layout::from_size_align(24, 256).unwrap();
    let aligned = with_role(Role::Model, || {
        #[allow(unsafe_code)]
        // SAFETY: a valid non-zero layout; freed below with the same layout.
        unsafe {
            std::alloc::alloc(layout)
        }
    });
    assert!(is_pool_block(aligned));
    assert_eq!(aligned as usize % 256, 0);
    #[allow(unsafe_code)]
    // SAFETY: allocated above with `layout`.
    unsafe {
        std::alloc::dealloc(aligned, layout)
    };

    // Growth by realloc keeps the contents and stays in the pool.
    let grown = with_role(Role::Model, || {
        let mut v: Vec<u32> = Vec::with_capacity(4);
        for i in 0..5000u32 {
            v.push(i);
        }
        v
    });
    assert!(is_pool_block(grown.as_ptr().cast()));
    assert!(grown.iter().enumerate().all(|(i, x)| *x == i as u32));

    // Freed on another thread, outside the model role: back to the pool all the same.
    let c = with_role(Role::Model, || black_box(vec![7u8; 3000]));
    let c_addr = c.as_ptr() as usize;
    std::thread::spawn(move || drop(c)).join().unwrap();
    let d = with_role(Role::Model, || black_box(vec![1u8; 3000]));
    assert_eq!(d.as_ptr() as usize, c_addr);

    // More than the region holds: the system allocator takes it, and it is counted.
    let big = with_role(Role::Model, || black_box(vec![0u8; 2 << 20]));
    assert!(!is_pool_block(big.as_ptr()));
    assert_eq!(MODEL_ALLOCATIONS.load(Ordering::Relaxed), misses + 1);
    assert!(POOL_ALLOCATIONS.load(Ordering::Relaxed) > served);
    drop((b, grown, d, big, outside));
}
