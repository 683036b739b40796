//! The allocation probe and the model's memory pool.
//!
//! [`CountingAllocator`] is the binary's and the allocation tests' global allocator. It counts
//! the allocations of the hot-loop threads by [`Role`], and serves the model call (tract's
//! `run()`, which allocates its per-node tensors on every call) from a pool reserved once at
//! start-up ([`reserve_model_pool`]) instead of the system allocator:
//!
//! - the pool is one region cut into power-of-two blocks, 16 B to 64 MiB, with a free list
//!   per size; a freed block goes back to its list and the next call of the same shape
//!   takes it again, so after the first calls the pool neither grows nor touches `malloc`;
//! - a block is carved from the region only when its list is empty (the first calls);
//!   [`POOL_CARVED_BYTES`] is the high-water mark;
//! - when the region is exhausted (or never reserved), a model-role allocation goes to the
//!   system allocator and counts in [`MODEL_ALLOCATIONS`]; the allocation test asserts that
//!   this stays zero after warm-up.
//!
//! Blocks freed on another thread (a tensor dropped at shutdown) go back to the pool too:
//! the pool is a short spin lock around the lists, held for a few instructions.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};

/// Who is running on a thread, for the allocation probe.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Role {
    /// Not part of the hot loop (start-up, status, HTTP, the test harness).
    Other = 0,
    /// A hot-loop thread after its warm-up.
    Hot = 1,
    /// A hot-loop thread inside the model call (served by the pool).
    Model = 2,
}

thread_local! {
    static ROLE: Cell<u8> = const { Cell::new(0) };
}

/// Allocations on hot threads outside the model (must stay zero).
pub static HOT_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
/// Allocations inside the model call that the pool could not serve (went to the system).
pub static MODEL_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
/// Allocations inside the model call served by the pool.
pub static POOL_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
/// Bytes of the pool's region carved into blocks so far (its high-water mark).
pub static POOL_CARVED_BYTES: AtomicUsize = AtomicUsize::new(0);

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

const MIN_CLASS_LOG2: u32 = 4;
const MAX_CLASS_LOG2: u32 = 26;
const CLASSES: usize = (MAX_CLASS_LOG2 - MIN_CLASS_LOG2 + 1) as usize;
const REGION_ALIGN: usize = 4096;

struct Pool {
    lock: AtomicBool,
    base: AtomicUsize,
    len: AtomicUsize,
    /// Offset of the first uncarved byte (guarded by `lock`).
    bump: AtomicUsize,
    /// Free-list heads per class (0 = empty; guarded by `lock`). A free block holds the
    /// address of the next one in its first word.
    heads: [AtomicUsize; CLASSES],
}

static POOL: Pool = Pool {
    lock: AtomicBool::new(false),
    base: AtomicUsize::new(0),
    len: AtomicUsize::new(0),
    bump: AtomicUsize::new(0),
    heads: [const { AtomicUsize::new(0) }; CLASSES],
};

/// Why the pool could not be reserved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PoolError {
    AlreadyReserved,
    BadSize(usize),
    OutOfMemory(usize),
}

impl std::fmt::Display for PoolError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::AlreadyReserved => write!(f, "the model pool is already reserved"),
            Self::BadSize(b) => write!(f, "model pool of {b} bytes: must be 1 MiB to 4 GiB"),
            Self::OutOfMemory(b) => write!(f, "cannot reserve a model pool of {b} bytes"),
        }
    }
}

impl std::error::Error for PoolError {}

/// Reserves the model pool: `bytes` from the system allocator, once, at start-up. Only
/// useful where [`CountingAllocator`] is the global allocator.
pub fn reserve_model_pool(bytes: usize) -> Result<(), PoolError> {
    if !(1 << 20..=1 << 32).contains(&bytes) {
        return Err(PoolError::BadSize(bytes));
    }
    let layout =
        Layout::from_size_align(bytes, REGION_ALIGN).map_err(|_| PoolError::BadSize(bytes))?;
    lock();
    let result = if POOL.base.load(Ordering::Relaxed) != 0 {
        Err(PoolError::AlreadyReserved)
    } else {
        #[allow(
            unsafe_code,
            reason = "the pool's region comes from the system allocator"
        )]
        // SAFETY: a non-zero size and a valid power-of-two alignment; never freed.
        let p = unsafe { System.alloc(layout) } as usize;
        if p == 0 {
            Err(PoolError::OutOfMemory(bytes))
        } else {
            POOL.len.store(bytes, Ordering::Relaxed);
            POOL.bump.store(0, Ordering::Relaxed);
            POOL.base.store(p, Ordering::Release);
            Ok(())
        }
    };
    unlock();
    result
}

/// The pool's region size, bytes (0 when none was reserved).
pub fn model_pool_bytes() -> usize {
    POOL.len.load(Ordering::Relaxed)
}

fn lock() {
    while POOL
        .lock
        .compare_exchange_weak(false, true, Ordering::Acquire, Ordering::Relaxed)
        .is_err()
    {
        std::hint::spin_loop();
    }
}

fn unlock() {
    POOL.lock.store(false, Ordering::Release);
}

/// The size class of a layout: index and block size.
fn class_of(layout: Layout) -> Option<(usize, usize)> {
    let size = layout.size().max(layout.align()).max(1 << MIN_CLASS_LOG2);
    let block = size.checked_next_power_of_two()?;
    let log2 = block.trailing_zeros();
    if log2 > MAX_CLASS_LOG2 || layout.align() > REGION_ALIGN {
        return None;
    }
    Some(((log2 - MIN_CLASS_LOG2) as usize, block))
}

/// Whether `ptr` lies in the model pool's region.
pub fn is_pool_block(ptr: *const u8) -> bool {
    in_pool(ptr as *mut u8)
}

fn in_pool(ptr: *mut u8) -> bool {
    let base = POOL.base.load(Ordering::Acquire);
    let p = ptr as usize;
    base != 0 && p >= base && p < base + POOL.len.load(Ordering::Relaxed)
}

#[allow(
    unsafe_code,
    reason = "free-list links live in the free blocks themselves"
)]
fn pool_alloc(layout: Layout) -> *mut u8 {
    let Some((class, block)) = class_of(layout) else {
        return std::ptr::null_mut();
    };
    let base = POOL.base.load(Ordering::Acquire);
    if base == 0 {
        return std::ptr::null_mut();
    }
    lock();
    let head = POOL.heads[class].load(Ordering::Relaxed);
    let p = if head != 0 {
        // SAFETY: `head` is a free block of this class inside the region; its first word
        // holds the next free block (written by `pool_free`).
        let next = unsafe { (head as *const usize).read() };
        POOL.heads[class].store(next, Ordering::Relaxed);
        head
    } else {
        let align = block.min(REGION_ALIGN);
        let bump = POOL.bump.load(Ordering::Relaxed);
        let start = (base + bump).next_multiple_of(align);
        let end = start + block;
        if end > base + POOL.len.load(Ordering::Relaxed) {
            0
        } else {
            POOL.bump.store(end - base, Ordering::Relaxed);
            POOL_CARVED_BYTES.store(end - base, Ordering::Relaxed);
            start
        }
    };
    unlock();
    if p != 0 {
        POOL_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
    p as *mut u8
}

#[allow(
    unsafe_code,
    reason = "free-list links live in the free blocks themselves"
)]
fn pool_free(ptr: *mut u8, layout: Layout) {
    let Some((class, _)) = class_of(layout) else {
        return;
    };
    lock();
    let head = POOL.heads[class].load(Ordering::Relaxed);
    // SAFETY: `ptr` is a block of this class inside the region (checked by the caller via
    // `in_pool`; the layout is the one it was allocated with), at least 16 bytes and
    // 16-aligned, no longer used by its owner.
    unsafe { (ptr as *mut usize).write(head) };
    POOL.heads[class].store(ptr as usize, Ordering::Relaxed);
    unlock();
}

/// The global allocator of the binary and the allocation tests (see the module docs).
#[derive(Debug)]
pub struct CountingAllocator;

#[allow(
    unsafe_code,
    reason = "a GlobalAlloc implementation is unsafe by definition"
)]
// SAFETY: blocks outside the pool are forwarded unchanged to the system allocator; pool
// blocks are distinct, aligned to their size (up to 4 KiB, at least the layout's alignment)
// and returned to the pool only by `dealloc` with their own layout. The bookkeeping touches
// only atomics and a const-initialized thread-local Cell (no allocation, no destructor).
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        match role() {
            1 => {
                HOT_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
            }
            2 => {
                let p = pool_alloc(layout);
                if !p.is_null() {
                    return p;
                }
                MODEL_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
            }
            _ => {}
        }
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if in_pool(ptr) {
            pool_free(ptr, layout);
        } else {
            // SAFETY: ptr came from System.alloc/realloc with this layout.
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if role() == 2 {
            let p = pool_alloc(layout);
            if !p.is_null() {
                // SAFETY: a fresh pool block of at least `layout.size()` bytes.
                unsafe { p.write_bytes(0, layout.size()) };
                return p;
            }
            MODEL_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        } else if role() == 1 {
            HOT_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if !in_pool(ptr) && role() != 2 {
            if role() == 1 {
                HOT_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
            }
            // SAFETY: forwarded unchanged.
            return unsafe { System.realloc(ptr, layout, new_size) };
        }
        let Ok(new_layout) = Layout::from_size_align(new_size, layout.align()) else {
            return std::ptr::null_mut();
        };
        // SAFETY: a valid non-zero layout (new_size > 0 by the realloc contract).
        let p = unsafe { self.alloc(new_layout) };
        if !p.is_null() {
            // SAFETY: both blocks hold at least the smaller size and do not overlap.
            unsafe { std::ptr::copy_nonoverlapping(ptr, p, layout.size().min(new_size)) };
            // SAFETY: ptr was allocated by this allocator with `layout`.
            unsafe { self.dealloc(ptr, layout) };
        }
        p
    }
}
