//! democap's real hardware adapters. Each implements a port trait of `democap_core::ports`
//! that the simulator (`democap-sim`) implements too; the pipeline never knows which it has.
//!
//! - [`MonotonicClock`]: the host's `CLOCK_MONOTONIC` ([`democap_core::ports::Clock`]).
//! - [`d415`]: the hardware-monitor client over a transport trait (bulk via rusb, the UVC
//!   extension unit, a replaying fake) and the per-camera device state machine.
//! - [`usb`]: finding the D415s through sysfs and libusb (port path, serial, speed, video
//!   nodes), the bulk transport, hot-plug ([`usb::BusWatcher`]).
//! - [`v4l2`]: the depth function's nodes, mmap streaming and controls; [`v4l2::D415Camera`],
//!   the `CameraSource` of a real camera.
//! - [`kernel`]: the raw ioctls and mappings behind [`v4l2`] (the crate's only `unsafe`).
//! - [`bringup`]: one camera from the bus to streaming.
//! - [`profile`]: board profiles (GPIO chip and lines, USB 3 controllers).
//! - [`gpio`]: the hardware trigger on a GPIO line (gpiod), absolute deadlines; the status
//!   LED; the loop-back jitter measurement.
//!
//! None of this has met a real D415 yet: each piece is tested against fixtures, fakes, and
//! where the environment has them the kernel's vivid and GPIO drivers (the boot test).

pub mod bringup;
pub mod d415;
pub mod gpio;
pub mod kernel;
pub mod profile;
pub mod realtime;
pub mod systemd;
pub mod usb;
pub mod v4l2;

use democap_core::ports::Clock;
use rustix::time::{ClockId, clock_gettime};

/// `CLOCK_MONOTONIC`, nanoseconds: the clock V4L2 buffer timestamps and the D4XX metadata
/// use, so frame times and host times are directly comparable.
#[derive(Clone, Copy, Debug, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_nanos(&self) -> u64 {
        let t = clock_gettime(ClockId::Monotonic);
        (t.tv_sec as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(t.tv_nsec as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    #[test]
    fn monotonic_and_in_nanoseconds() {
        let clock = MonotonicClock;
        let a = clock.now_nanos();
        let start = Instant::now();
        std::thread::sleep(Duration::from_millis(20));
        let b = clock.now_nanos();
        let elapsed = start.elapsed().as_nanos() as u64;
        assert!(b > a);
        // Within 10 ms of what std measured over the same sleep.
        assert!(
            (b - a).abs_diff(elapsed) < 10_000_000,
            "{} vs {elapsed}",
            b - a
        );
    }
}
