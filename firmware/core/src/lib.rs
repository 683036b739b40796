//! democap's pure core: everything between a camera's pixels and a pose frame on the wire
//! that needs no I/O.
//!
//! `#![no_std]`, no `alloc`, no `unsafe`. Every function takes its buffers and its notion of
//! time from the caller; capacity problems are counted flags or typed errors, never
//! reallocations or panics.
//!
//! World frame (see ARCHITECTURE.md): right-handed, millimetres, **Y up**, origin on the floor
//! at the centre of the capture volume. Camera frame: the RealSense convention, x right,
//! y down, z forward along the optical axis, millimetres. Pixel coordinates put the centre of
//! pixel (column i, row j) at (i, j).
#![no_std]
#![forbid(unsafe_code)]

#[cfg(test)]
extern crate std;

pub mod body;
pub mod d415;
pub mod decode;
pub mod detect;
pub mod frame;
pub mod fuse;
pub mod health;
pub mod math;
pub mod normalize;
pub mod osc;
pub mod pipeline;
pub mod ports;
pub mod refine;
pub mod render;
pub mod sync;
pub mod wire;

pub use glam;
pub use heapless;
