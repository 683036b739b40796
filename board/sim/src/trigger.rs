//! The simulated clock and hardware trigger. The trigger posts each pulse on a board the
//! simulated cameras read, as the sync cable would reach real ones.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use democap_core::ports::{Clock, Trigger, TriggerPulse};

use crate::SimError;

/// A monotonic clock that moves only when told to: deterministic tests.
#[derive(Clone, Debug, Default)]
pub struct SimClock {
    nanos: Arc<AtomicU64>,
}

impl SimClock {
    pub fn new() -> Self {
        Self::default()
    }

    /// Moves the clock forward by `delta_nanos`.
    pub fn advance(&self, delta_nanos: u64) {
        self.nanos.fetch_add(delta_nanos, Ordering::SeqCst);
    }

    /// Moves the clock to `t_nanos` if that is later than now.
    pub fn advance_to(&self, t_nanos: u64) {
        self.nanos.fetch_max(t_nanos, Ordering::SeqCst);
    }
}

impl Clock for SimClock {
    fn now_nanos(&self) -> u64 {
        self.nanos.load(Ordering::SeqCst)
    }
}

/// The latest pulse, shared between the trigger and the cameras it drives.
#[derive(Debug, Default)]
pub struct PulseBoard {
    latest: Mutex<Option<TriggerPulse>>,
}

impl PulseBoard {
    pub fn post(&self, pulse: TriggerPulse) {
        match self.latest.lock() {
            Ok(mut g) => *g = Some(pulse),
            Err(poisoned) => *poisoned.into_inner() = Some(pulse),
        }
    }

    pub fn latest(&self) -> Option<TriggerPulse> {
        match self.latest.lock() {
            Ok(g) => *g,
            Err(poisoned) => *poisoned.into_inner(),
        }
    }
}

/// Pulse k at start + k / fps on the simulated clock (which it advances).
#[derive(Debug)]
pub struct SimTrigger {
    frame_rate_hz: f32,
    start_nanos: u64,
    next_index: u64,
    clock: SimClock,
    board: Arc<PulseBoard>,
}

impl SimTrigger {
    pub fn new(frame_rate_hz: f32, clock: SimClock, board: Arc<PulseBoard>) -> Self {
        Self {
            frame_rate_hz,
            start_nanos: clock.now_nanos(),
            next_index: 0,
            clock,
            board,
        }
    }

    /// Time of pulse `index`.
    pub fn pulse_time_nanos(&self, index: u64) -> u64 {
        self.start_nanos + (index as f64 * 1e9 / self.frame_rate_hz as f64).round() as u64
    }
}

impl Trigger for SimTrigger {
    type Error = SimError;

    fn frame_rate_hz(&self) -> f32 {
        self.frame_rate_hz
    }

    fn fire(&mut self) -> Result<TriggerPulse, SimError> {
        let pulse = TriggerPulse {
            index: self.next_index,
            time_nanos: self.pulse_time_nanos(self.next_index),
        };
        self.clock.advance_to(pulse.time_nanos);
        self.board.post(pulse);
        self.next_index += 1;
        Ok(pulse)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pulses_at_k_over_fps_and_clock_follows() {
        let clock = SimClock::new();
        let board = Arc::new(PulseBoard::default());
        let mut t = SimTrigger::new(90.0, clock.clone(), board.clone());
        assert!(board.latest().is_none());
        for k in 0..200u64 {
            let p = t.fire().unwrap();
            assert_eq!(p.index, k);
            assert_eq!(p.time_nanos, (k as f64 * 1e9 / 90.0).round() as u64);
            assert_eq!(clock.now_nanos(), p.time_nanos);
            assert_eq!(board.latest(), Some(p));
        }
        clock.advance(5);
        assert_eq!(clock.now_nanos(), t.pulse_time_nanos(199) + 5);
    }
}
