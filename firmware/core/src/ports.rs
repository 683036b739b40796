//! Port traits: the small interfaces through which the box meets hardware. The real adapters
//! (D415 over rusb + V4L2, GPIO trigger over gpiod, the monotonic clock) live in `board/`, the
//! simulated ones in `board/sim`; the pipeline is generic over these traits and never knows
//! which it has. Configuration belongs to constructors, not to the traits; every method that
//! can fail is fallible, and errors expose a [`ErrorKind`].

use crate::frame::{DepthFrame, Intrinsics, IrFrame};

/// What kind of failure an adapter error is, so generic code can react without knowing the
/// adapter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorKind {
    /// Nothing arrived in time; trying again may work.
    Timeout,
    /// The device is gone (unplugged, node vanished).
    Disconnected,
    /// Something arrived but is unusable (wrong size, corrupt).
    BadFrame,
    /// The device or line is held by someone else.
    Busy,
    /// Anything else.
    Other,
}

/// An adapter error.
pub trait Error: core::fmt::Debug + core::fmt::Display {
    fn kind(&self) -> ErrorKind;
}

/// A monotonic clock in nanoseconds.
pub trait Clock {
    fn now_nanos(&self) -> u64;
}

/// One sync pulse sent to the cameras.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TriggerPulse {
    /// Pulse number since the trigger started.
    pub index: u64,
    /// When the pulse's rising edge was sent, on the host's monotonic clock.
    pub time_nanos: u64,
}

/// The hardware sync source.
pub trait Trigger {
    type Error: Error;
    /// Nominal frame rate.
    fn frame_rate_hz(&self) -> f32;
    /// Waits for the next pulse deadline, emits the pulse and reports it.
    fn fire(&mut self) -> Result<TriggerPulse, Self::Error>;
}

/// Per-frame metadata a camera reports (the D4XX metadata on a real D415).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameMeta {
    pub camera_id: u8,
    /// The camera's hardware frame counter (does not reset together across cameras).
    pub frame_counter: u32,
    /// Mid-exposure time on the camera's own clock, microseconds.
    pub mid_exposure_device_micros: u64,
    /// When the frame reached the host, monotonic nanoseconds.
    pub arrival_nanos: u64,
    pub exposure_micros: u32,
}

/// A frame pair lent by a camera until the next call.
#[derive(Clone, Copy, Debug)]
pub struct CameraFrame<'a> {
    pub meta: FrameMeta,
    pub ir: IrFrame<'a>,
    pub depth: DepthFrame<'a>,
}

/// A depth camera delivering pixel-aligned IR and depth.
pub trait CameraSource {
    type Error: Error;
    fn camera_id(&self) -> u8;
    /// Rectified intrinsics of the configured mode.
    fn intrinsics(&self) -> Intrinsics;
    /// The next frame pair; the buffers stay valid until the next call.
    fn next_frame(&mut self) -> Result<CameraFrame<'_>, Self::Error>;
}

/// The status LED: one output line, on or off. The blink pattern that shows the box's
/// health is [`crate::health::led_on`]; adapters only switch the line.
pub trait StatusLed {
    type Error: Error;
    fn set(&mut self, on: bool) -> Result<(), Self::Error>;
}
