//! The hardware trigger: ~100 us pulses on a GPIO output line (through the 1.8 V level
//! shifter, docs/wiring.md) at the nominal frame rate, on absolute deadlines of
//! CLOCK_MONOTONIC, each pulse's timestamp recorded. Implements the core's `Trigger`, like
//! the simulated trigger. The status LED ([`GpioLed`]) is one more output line, switched by
//! the app's LED thread in the pattern `democap_core::health::led_on` gives.
//!
//! Not exercised on this machine (no GPIO chip here); `tests/gpio_trigger.rs` runs against a
//! kernel `gpio-sim` chip where the environment provides one (the field issue's emulated
//! boot), and is ignored elsewhere.

use std::fmt;

use democap_core::ports::{Clock, Error, ErrorKind, StatusLed, Trigger, TriggerPulse};
use rustix::thread::clock_nanosleep_absolute;
use rustix::time::{ClockId, Timespec};

use crate::MonotonicClock;

/// Width of each pulse (a slave D415 wants ~100 us).
pub const PULSE_WIDTH_NANOS: u64 = 100_000;

#[derive(Debug)]
pub enum GpioError {
    /// No GPIO chip with this label.
    NoChip {
        label: String,
        /// Chips that exist but could not be opened, with why (a permission problem shows
        /// here, not as a missing chip).
        unopened: Vec<String>,
    },
    /// The line could not be requested (busy: another consumer holds it; or absent).
    Line {
        line: u32,
        message: String,
    },
    /// Setting the value failed.
    Write {
        message: String,
    },
    BadRate,
}

impl fmt::Display for GpioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NoChip { label, unopened } => {
                write!(
                    f,
                    "no GPIO chip labelled '{label}' (check the board profile with gpiodetect)"
                )?;
                if !unopened.is_empty() {
                    write!(
                        f,
                        "; could not open {}: the service user needs the gpio group \
                         (udev rule 99-democap.rules, SupplementaryGroups=gpio)",
                        unopened.join(", ")
                    )?;
                }
                Ok(())
            }
            Self::Line { line, message } => write!(
                f,
                "cannot use GPIO line {line} ({message}); is another program holding it?"
            ),
            Self::Write { message } => write!(f, "GPIO write failed: {message}"),
            Self::BadRate => write!(f, "trigger frame rate must be in (0, 300] Hz"),
        }
    }
}

impl std::error::Error for GpioError {}

impl Error for GpioError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::NoChip { .. } => ErrorKind::Disconnected,
            Self::Line { .. } => ErrorKind::Busy,
            _ => ErrorKind::Other,
        }
    }
}

/// The first GPIO chip whose label is `label`.
pub fn find_chip(label: &str) -> Result<gpiod::Chip, GpioError> {
    let mut unopened = Vec::new();
    for path in gpiod::Chip::list_devices().unwrap_or_default() {
        match gpiod::Chip::new(&path) {
            Ok(chip) if chip.label() == label => return Ok(chip),
            Ok(_) => {}
            Err(e) => unopened.push(format!("{} ({e})", path.display())),
        }
    }
    Err(GpioError::NoChip {
        label: label.to_string(),
        unopened,
    })
}

/// Requests `line` of `chip` as an output held low, in the name of `consumer`.
fn request_output(
    chip: &gpiod::Chip,
    line: u32,
    consumer: &str,
) -> Result<gpiod::Lines<gpiod::Output>, GpioError> {
    let opts = gpiod::Options::output([line])
        .values([false])
        .consumer(consumer);
    chip.request_lines(opts).map_err(|e| GpioError::Line {
        line,
        message: e.to_string(),
    })
}

/// Pulses on absolute deadlines.
pub struct GpioTrigger {
    line: gpiod::Lines<gpiod::Output>,
    line_id: u32,
    frame_rate_hz: f32,
    start_nanos: u64,
    next_index: u64,
    clock: MonotonicClock,
}

impl fmt::Debug for GpioTrigger {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("GpioTrigger")
            .field("line", &self.line_id)
            .field("frame_rate_hz", &self.frame_rate_hz)
            .field("next_index", &self.next_index)
            .finish_non_exhaustive()
    }
}

fn timespec(nanos: u64) -> Timespec {
    Timespec {
        tv_sec: (nanos / 1_000_000_000) as _,
        tv_nsec: (nanos % 1_000_000_000) as _,
    }
}

impl GpioTrigger {
    /// Requests `line` of `chip` as an output held low.
    pub fn new(chip: &gpiod::Chip, line: u32, frame_rate_hz: f32) -> Result<Self, GpioError> {
        if !(frame_rate_hz > 0.0 && frame_rate_hz <= 300.0) {
            return Err(GpioError::BadRate);
        }
        let lines = request_output(chip, line, "democap-trigger")?;
        let clock = MonotonicClock;
        Ok(Self {
            line: lines,
            line_id: line,
            frame_rate_hz,
            // First pulse one period from now.
            start_nanos: clock.now_nanos() + (1e9 / frame_rate_hz as f64) as u64,
            next_index: 0,
            clock,
        })
    }

    fn deadline(&self, index: u64) -> u64 {
        self.start_nanos + (index as f64 * 1e9 / self.frame_rate_hz as f64).round() as u64
    }

    fn set(&self, high: bool) -> Result<(), GpioError> {
        self.line.set_values([high]).map_err(|e| GpioError::Write {
            message: e.to_string(),
        })
    }
}

impl Trigger for GpioTrigger {
    type Error = GpioError;

    fn frame_rate_hz(&self) -> f32 {
        self.frame_rate_hz
    }

    /// Sleeps to the next deadline, raises the line, records the time, and lowers it
    /// ~100 us later. A deadline already missed (the box fell behind) is skipped, not
    /// pulsed late, so the cameras keep the nominal rate.
    fn fire(&mut self) -> Result<TriggerPulse, GpioError> {
        let now = self.clock.now_nanos();
        while self.deadline(self.next_index) + PULSE_WIDTH_NANOS < now {
            self.next_index += 1;
        }
        let deadline = self.deadline(self.next_index);
        // EINTR only shortens the sleep; the pulse then goes out a little early, which the
        // recorded timestamp shows.
        let _ = clock_nanosleep_absolute(ClockId::Monotonic, &timespec(deadline));
        self.set(true)?;
        let time_nanos = self.clock.now_nanos();
        let _ = clock_nanosleep_absolute(
            ClockId::Monotonic,
            &timespec(time_nanos + PULSE_WIDTH_NANOS),
        );
        self.set(false)?;
        let pulse = TriggerPulse {
            index: self.next_index,
            time_nanos,
        };
        self.next_index += 1;
        Ok(pulse)
    }
}

/// The status LED on a GPIO output line (lit = high).
pub struct GpioLed {
    line: gpiod::Lines<gpiod::Output>,
    line_id: u32,
}

impl fmt::Debug for GpioLed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("GpioLed")
            .field("line", &self.line_id)
            .finish_non_exhaustive()
    }
}

impl GpioLed {
    /// Requests `line` of `chip` as an output, off.
    pub fn new(chip: &gpiod::Chip, line: u32) -> Result<Self, GpioError> {
        let lines = request_output(chip, line, "democap-status-led")?;
        Ok(Self {
            line: lines,
            line_id: line,
        })
    }
}

impl StatusLed for GpioLed {
    type Error = GpioError;

    fn set(&mut self, on: bool) -> Result<(), GpioError> {
        self.line.set_values([on]).map_err(|e| GpioError::Write {
            message: e.to_string(),
        })
    }
}
