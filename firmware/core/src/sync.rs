//! Frame grouping: which trigger pulse each camera frame belongs to. Each camera stamps
//! frames with its own clock (mid-exposure, device microseconds); per camera a linear fit maps
//! that clock to the host's (offset and drift), learned from frames paired with pulses. A
//! frame goes to the pulse whose expected mid-exposure time is nearest, within a quarter of
//! the frame period. A camera whose frames keep missing the pulses (a slave that free-runs
//! after missed pulses, or a clock that drifted) is reported out of sync and relearned from
//! scratch, without a restart.

use crate::ports::{FrameMeta, TriggerPulse};

/// Cameras the grouper tracks.
pub const MAX_CAMERAS: usize = 8;
/// Recent pulses kept for matching.
pub const PULSE_HISTORY: usize = 16;
/// Pairs in each camera's clock fit.
const FIT_WINDOW: usize = 128;
/// Pairs before a camera's fit is trusted.
const MIN_FIT_PAIRS: usize = 8;
/// Consecutive misses that declare a camera out of sync.
const MISSES_TO_RESYNC: u32 = 5;

#[derive(Clone, Copy, Debug)]
struct ClockFit {
    pairs: [(f64, f64); FIT_WINDOW],
    len: usize,
    next: usize,
    origin: Option<(u64, u64)>,
    slope: f64,
    intercept: f64,
}

impl ClockFit {
    const fn new() -> Self {
        Self {
            pairs: [(0.0, 0.0); FIT_WINDOW],
            len: 0,
            next: 0,
            origin: None,
            slope: 1000.0,
            intercept: 0.0,
        }
    }

    fn add(&mut self, device_micros: u64, host_nanos: u64) {
        let (d0, h0) = *self.origin.get_or_insert((device_micros, host_nanos));
        let x = device_micros as f64 - d0 as f64;
        let y = host_nanos as f64 - h0 as f64;
        self.pairs[self.next] = (x, y);
        self.next = (self.next + 1) % FIT_WINDOW;
        self.len = (self.len + 1).min(FIT_WINDOW);
        let n = self.len as f64;
        let (mut sx, mut sy) = (0.0, 0.0);
        for (x, y) in &self.pairs[..self.len] {
            sx += x;
            sy += y;
        }
        let (mx, my) = (sx / n, sy / n);
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for (x, y) in &self.pairs[..self.len] {
            sxx += (x - mx) * (x - mx);
            sxy += (x - mx) * (y - my);
        }
        if sxx > 0.0 {
            self.slope = sxy / sxx;
        }
        self.intercept = my - self.slope * mx;
    }

    fn host_nanos(&self, device_micros: u64) -> Option<f64> {
        let (d0, h0) = self.origin?;
        Some(h0 as f64 + self.intercept + self.slope * (device_micros as f64 - d0 as f64))
    }
}

/// One camera's sync state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SyncState {
    /// Learning its clock from frames paired with pulses by arrival time.
    Learning,
    Synced,
}

#[derive(Clone, Copy, Debug)]
struct Camera {
    fit: ClockFit,
    state: SyncState,
    misses: u32,
    resyncs: u32,
    last_error_nanos: i64,
}

/// Where a frame went.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Assignment {
    /// The frame belongs to this pulse; `error_nanos` is its mapped mid-exposure time minus
    /// the pulse's expected one.
    Pulse { index: u64, error_nanos: i64 },
    /// No pulse fits (the camera is out of sync, or the pulse is no longer remembered).
    Unmatched,
}

/// A camera's sync health for the status.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SyncHealth {
    pub state: SyncState,
    /// Its clock's drift against the host's, parts per million.
    pub drift_ppm: f64,
    pub last_error_nanos: i64,
    /// Times it was declared out of sync and relearned.
    pub resyncs: u32,
}

/// Assigns camera frames to trigger pulses.
#[derive(Clone, Debug)]
pub struct FrameGrouper {
    period_nanos: u64,
    pulses: [Option<TriggerPulse>; PULSE_HISTORY],
    cameras: [Camera; MAX_CAMERAS],
}

impl FrameGrouper {
    pub fn new(frame_rate_hz: f32) -> Self {
        let camera = Camera {
            fit: ClockFit::new(),
            state: SyncState::Learning,
            misses: 0,
            resyncs: 0,
            last_error_nanos: 0,
        };
        Self {
            period_nanos: (1e9 / frame_rate_hz.max(1.0) as f64) as u64,
            pulses: [None; PULSE_HISTORY],
            cameras: [camera; MAX_CAMERAS],
        }
    }

    /// Remembers a pulse sent to the cameras.
    pub fn pulse(&mut self, pulse: TriggerPulse) {
        self.pulses[(pulse.index % PULSE_HISTORY as u64) as usize] = Some(pulse);
    }

    fn expected_mid_nanos(p: &TriggerPulse, exposure_micros: u32) -> u64 {
        p.time_nanos + exposure_micros as u64 * 500
    }

    /// Assigns one frame of camera slot `slot`.
    pub fn assign(&mut self, slot: usize, meta: &FrameMeta) -> Assignment {
        let Some(cam) = self.cameras.get_mut(slot) else {
            return Assignment::Unmatched;
        };
        let window = (self.period_nanos / 4) as f64;
        let pulses = self.pulses;
        let best = |target: f64| {
            pulses
                .iter()
                .flatten()
                .map(|p| {
                    (
                        p,
                        target - Self::expected_mid_nanos(p, meta.exposure_micros) as f64,
                    )
                })
                .min_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
                .map(|(p, e)| (*p, e))
        };
        match cam.state {
            SyncState::Learning => {
                // The latest pulse before the frame arrived.
                let Some(p) = pulses
                    .iter()
                    .flatten()
                    .filter(|p| p.time_nanos < meta.arrival_nanos)
                    .max_by_key(|p| p.time_nanos)
                    .copied()
                else {
                    return Assignment::Unmatched;
                };
                cam.fit.add(
                    meta.mid_exposure_device_micros,
                    Self::expected_mid_nanos(&p, meta.exposure_micros),
                );
                if cam.fit.len >= MIN_FIT_PAIRS {
                    cam.state = SyncState::Synced;
                }
                Assignment::Pulse {
                    index: p.index,
                    error_nanos: 0,
                }
            }
            SyncState::Synced => {
                let Some(mapped) = cam.fit.host_nanos(meta.mid_exposure_device_micros) else {
                    return Assignment::Unmatched;
                };
                match best(mapped) {
                    Some((p, e)) if e.abs() <= window => {
                        cam.misses = 0;
                        cam.last_error_nanos = e as i64;
                        cam.fit.add(
                            meta.mid_exposure_device_micros,
                            Self::expected_mid_nanos(&p, meta.exposure_micros),
                        );
                        Assignment::Pulse {
                            index: p.index,
                            error_nanos: e as i64,
                        }
                    }
                    other => {
                        cam.last_error_nanos = other.map_or(i64::MAX, |(_, e)| e as i64);
                        cam.misses += 1;
                        if cam.misses >= MISSES_TO_RESYNC {
                            cam.fit = ClockFit::new();
                            cam.state = SyncState::Learning;
                            cam.misses = 0;
                            cam.resyncs += 1;
                        }
                        Assignment::Unmatched
                    }
                }
            }
        }
    }

    pub fn health(&self, slot: usize) -> Option<SyncHealth> {
        let c = self.cameras.get(slot)?;
        Some(SyncHealth {
            state: c.state,
            // slope = host ns per device us = 1000 / (1 + drift).
            drift_ppm: (1000.0 / c.fit.slope - 1.0) * 1e6,
            last_error_nanos: c.last_error_nanos,
            resyncs: c.resyncs,
        })
    }
}
