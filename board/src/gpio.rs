//! The hardware trigger: ~100 us pulses on a GPIO output line (through the 1.8 V level
//! shifter, docs/wiring.md) at the nominal frame rate, on absolute deadlines of
//! CLOCK_MONOTONIC, each pulse's timestamp recorded. Implements the core's `Trigger`, like
//! the simulated trigger. The status LED ([`GpioLed`]) is one more output line, switched by
//! the app's LED thread in the pattern `democap_core::health::led_on` gives.
//!
//! Not exercised on this machine (no GPIO chip here); `tests/gpio_trigger.rs` runs against a
//! kernel GPIO chip where the environment provides one (the boot test's emulated PL061), and
//! is ignored elsewhere. [`LoopbackMonitor`] reads the trigger back on a wired input line.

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

/// The trigger's timing as seen on a loop-back input line: each rising edge's interval from
/// the one before, against the nominal period.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Jitter {
    pub edges: u64,
    /// Intervals longer than 1.5 periods: a pulse the trigger skipped or the input missed.
    pub gaps: u64,
    /// |interval - period| percentiles over the last [`JITTER_WINDOW`] intervals, µs.
    pub p50_micros: f64,
    pub p99_micros: f64,
    pub max_micros: f64,
}

impl fmt::Display for Jitter {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} edges, period jitter p50 {:.1} us, p99 {:.1} us, max {:.1} us, {} gaps",
            self.edges, self.p50_micros, self.p99_micros, self.max_micros, self.gaps
        )
    }
}

/// Intervals kept for the percentiles.
pub const JITTER_WINDOW: usize = 1024;

/// The edge-interval statistics (pure; fed by [`LoopbackMonitor`] or a test).
#[derive(Clone, Debug)]
pub struct JitterWindow {
    period_nanos: u64,
    errors_nanos: Box<[u64; JITTER_WINDOW]>,
    len: usize,
    next: usize,
    last_edge: Option<u64>,
    edges: u64,
    gaps: u64,
}

impl JitterWindow {
    pub fn new(frame_rate_hz: f32) -> Self {
        Self {
            period_nanos: (1e9 / f64::from(frame_rate_hz.max(1e-3))) as u64,
            errors_nanos: Box::new([0; JITTER_WINDOW]),
            len: 0,
            next: 0,
            last_edge: None,
            edges: 0,
            gaps: 0,
        }
    }

    /// One rising edge at `time_nanos` (monotonic).
    pub fn edge(&mut self, time_nanos: u64) {
        self.edges += 1;
        if let Some(last) = self.last_edge.replace(time_nanos) {
            let interval = time_nanos.saturating_sub(last);
            if interval > self.period_nanos * 3 / 2 {
                self.gaps += 1;
                return;
            }
            self.errors_nanos[self.next] = interval.abs_diff(self.period_nanos);
            self.next = (self.next + 1) % JITTER_WINDOW;
            self.len = (self.len + 1).min(JITTER_WINDOW);
        }
    }

    pub fn summary(&self) -> Jitter {
        let mut sorted: Vec<u64> = self.errors_nanos[..self.len].to_vec();
        sorted.sort_unstable();
        let at = |p: f64| {
            if sorted.is_empty() {
                0.0
            } else {
                let i = ((sorted.len() - 1) as f64 * p).round() as usize;
                sorted[i.min(sorted.len() - 1)] as f64 / 1000.0
            }
        };
        Jitter {
            edges: self.edges,
            gaps: self.gaps,
            p50_micros: at(0.5),
            p99_micros: at(0.99),
            max_micros: sorted.last().map_or(0.0, |m| *m as f64 / 1000.0),
        }
    }
}

/// Watches the loop-back input line (the board profile's `loopback_line`, wired to the
/// trigger output) with the kernel's edge events, on a thread of its own. The kernel stamps
/// each edge with CLOCK_MONOTONIC.
///
/// The thread blocks reading the next edge: dropping the monitor stops it at the next edge
/// (the trigger's next pulse), or with the process.
#[derive(Debug)]
pub struct LoopbackMonitor {
    window: std::sync::Arc<std::sync::Mutex<JitterWindow>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    pub line: u32,
}

impl LoopbackMonitor {
    pub fn start(chip: &gpiod::Chip, line: u32, frame_rate_hz: f32) -> Result<Self, GpioError> {
        let opts = gpiod::Options::input([line])
            .edge(gpiod::EdgeDetect::Rising)
            .consumer("democap-loopback");
        let mut lines: gpiod::Lines<gpiod::Input> =
            chip.request_lines(opts).map_err(|e| GpioError::Line {
                line,
                message: e.to_string(),
            })?;
        let window = std::sync::Arc::new(std::sync::Mutex::new(JitterWindow::new(frame_rate_hz)));
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (w, s) = (window.clone(), stop.clone());
        std::thread::Builder::new()
            .name("democap-loopback".into())
            .spawn(move || {
                while !s.load(std::sync::atomic::Ordering::Relaxed) {
                    match lines.read_event() {
                        Ok(event) => {
                            if let Ok(mut w) = w.lock() {
                                w.edge(event.time.as_nanos() as u64);
                            }
                        }
                        Err(_) => break,
                    }
                }
            })
            .map_err(|e| GpioError::Line {
                line,
                message: format!("cannot start the loop-back thread: {e}"),
            })?;
        Ok(Self { window, stop, line })
    }

    pub fn jitter(&self) -> Jitter {
        self.window.lock().map(|w| w.summary()).unwrap_or_default()
    }
}

impl Drop for LoopbackMonitor {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn jitter_percentiles_and_gaps_from_edge_times() {
        let mut w = JitterWindow::new(100.0); // 10 ms period
        let mut t = 1_000_000_000u64;
        // 100 intervals: 98 of exactly 10 ms, one 40 us long, one 200 us short.
        for i in 0..100u64 {
            w.edge(t);
            t += match i {
                10 => 10_040_000,
                50 => 9_800_000,
                _ => 10_000_000,
            };
        }
        // A missed pulse: 20 ms gap.
        t += 10_000_000;
        w.edge(t);
        let j = w.summary();
        assert_eq!(j.edges, 101);
        assert_eq!(j.gaps, 1);
        assert_eq!(j.p50_micros, 0.0);
        assert_eq!(j.max_micros, 200.0);
        assert!(j.p99_micros >= 40.0, "{j}");
        assert!(j.to_string().contains("101 edges"));
        assert_eq!(JitterWindow::new(90.0).summary(), Jitter::default());
    }
}
