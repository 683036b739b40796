//! The simulated status LED: it keeps what the line did, so tests and `/status` can read the
//! pattern the box showed.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use democap_core::ports::StatusLed;

use crate::SimError;

/// What a [`SimLed`] did; shared with whoever watches it.
#[derive(Debug, Default)]
pub struct LedRecord {
    /// The line now.
    pub on: AtomicBool,
    /// Off -> on switches since start.
    pub rising_edges: AtomicU64,
    /// Every switch, either way.
    pub switches: AtomicU64,
}

/// A status LED with no hardware behind it.
#[derive(Debug, Clone, Default)]
pub struct SimLed {
    record: Arc<LedRecord>,
}

impl SimLed {
    pub fn new() -> Self {
        Self::default()
    }

    /// The record this LED writes.
    pub fn record(&self) -> Arc<LedRecord> {
        self.record.clone()
    }
}

impl StatusLed for SimLed {
    type Error = SimError;

    fn set(&mut self, on: bool) -> Result<(), SimError> {
        let was = self.record.on.swap(on, Ordering::Relaxed);
        if was != on {
            self.record.switches.fetch_add(1, Ordering::Relaxed);
            if on {
                self.record.rising_edges.fetch_add(1, Ordering::Relaxed);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn it_counts_switches_and_rising_edges() {
        let mut led = SimLed::new();
        let r = led.record();
        for on in [true, true, false, true, false, false] {
            led.set(on).unwrap();
        }
        assert_eq!(r.switches.load(Ordering::Relaxed), 4);
        assert_eq!(r.rising_edges.load(Ordering::Relaxed), 2);
        assert!(!r.on.load(Ordering::Relaxed));
    }
}
