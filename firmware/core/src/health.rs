//! The box's health, judged once per status interval from that interval's counters, and the
//! status LED's blink pattern for each state. Pure: the caller counts, keeps the time and
//! switches the LED (`ports::StatusLed`).
//!
//! | state | LED | when |
//! |---|---|---|
//! | starting | a 100 ms flash each second | before the first status interval |
//! | ok | steady on | every camera delivered, calibrated, the model keeps up |
//! | degraded | 1 Hz blink (500 ms on) | any reason below except the two errors |
//! | error | 5 Hz blink (100 ms on) | no camera delivered a frame, or every model call failed |

/// The box's state as the status LED and `/status` show it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Health {
    Starting = 0,
    Ok = 1,
    Degraded = 2,
    Error = 3,
}

impl Health {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Starting => "starting",
            Self::Ok => "ok",
            Self::Degraded => "degraded",
            Self::Error => "error",
        }
    }

    /// The inverse of `as u8`; unknown values read as `Error`.
    pub fn from_u8(value: u8) -> Self {
        match value {
            0 => Self::Starting,
            1 => Self::Ok,
            2 => Self::Degraded,
            _ => Self::Error,
        }
    }
}

/// A camera delivered to fewer than 90 % of the interval's frame sets.
pub const CAMERA_MISSING: u16 = 1 << 0;
/// No camera delivered a frame in the interval (error).
pub const NO_CAMERA: u16 = 1 << 1;
/// No calibration: the camera poses are nominal, not measured.
pub const UNCALIBRATED: u16 = 1 << 2;
/// Some model calls failed.
pub const MODEL_FAILING: u16 = 1 << 3;
/// Every model call failed (error).
pub const MODEL_DOWN: u16 = 1 << 4;
/// More than 10 % of the frame sets were dropped before the model (it is behind).
pub const FALLING_BEHIND: u16 = 1 << 5;
/// A camera disagrees with its calibration (it was moved).
pub const CAMERA_MOVED: u16 = 1 << 6;

/// Reasons that make the state `Error` rather than `Degraded`.
pub const ERROR_REASONS: u16 = NO_CAMERA | MODEL_DOWN;

/// The names of the reason bits, in bit order.
pub const REASON_NAMES: [(u16, &str); 7] = [
    (CAMERA_MISSING, "camera missing"),
    (NO_CAMERA, "no camera delivers"),
    (UNCALIBRATED, "uncalibrated"),
    (MODEL_FAILING, "model calls failing"),
    (MODEL_DOWN, "every model call fails"),
    (FALLING_BEHIND, "model behind, frame sets dropped"),
    (CAMERA_MOVED, "camera moved, recalibrate"),
];

/// One status interval's counters.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct IntervalCounts {
    /// Frame sets assembled in the interval.
    pub frame_sets: u64,
    /// Cameras configured (at most 8 are judged).
    pub cameras: usize,
    /// Per camera: frame sets it delivered a usable frame to.
    pub delivered: [u64; 8],
    /// A calibration (or the simulator's exact poses) is in use.
    pub calibrated: bool,
    /// A camera disagrees with its calibration.
    pub camera_moved: bool,
    /// Model calls made and failed (0 and 0 when no model runs).
    pub model_calls: u64,
    pub model_failures: u64,
    /// Frame sets dropped before the model.
    pub dropped: u64,
}

/// The state and its reasons (bits above) for one interval. An interval without frame sets
/// says nothing about the cameras and keeps only the calibration reasons.
pub fn assess(c: &IntervalCounts) -> (Health, u16) {
    let mut reasons = 0u16;
    if !c.calibrated {
        reasons |= UNCALIBRATED;
    }
    if c.camera_moved {
        reasons |= CAMERA_MOVED;
    }
    if c.frame_sets > 0 {
        let judged = &c.delivered[..c.cameras.min(8)];
        if !judged.is_empty() && judged.iter().all(|&d| d == 0) {
            reasons |= NO_CAMERA;
        } else if judged.iter().any(|&d| d * 10 < c.frame_sets * 9) {
            reasons |= CAMERA_MISSING;
        }
        if c.dropped * 10 > c.frame_sets {
            reasons |= FALLING_BEHIND;
        }
    }
    if c.model_calls > 0 && c.model_failures >= c.model_calls {
        reasons |= MODEL_DOWN;
    } else if c.model_failures > 0 {
        reasons |= MODEL_FAILING;
    }
    let health = if reasons & ERROR_REASONS != 0 {
        Health::Error
    } else if reasons != 0 {
        Health::Degraded
    } else {
        Health::Ok
    };
    (health, reasons)
}

/// Whether the status LED is lit at `millis` (any monotonic millisecond count) in `health`.
pub fn led_on(health: Health, millis: u64) -> bool {
    match health {
        Health::Starting => millis % 1000 < 100,
        Health::Ok => true,
        Health::Degraded => millis % 1000 < 500,
        Health::Error => millis % 200 < 100,
    }
}

/// How well the cameras measured the performer over a status interval, from the mean of
/// the joint confidences the refinement gave (each the chance that joint is within 50 mm,
/// `refine::Refiner::joint_confidence`). Not the box's health: a performer near the edge of
/// the capture volume, or turned so half the body is hidden, is measured worse by the same
/// working box.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Coverage {
    /// Nothing refined in the interval (no model, no refinement, or no solved set).
    Unknown,
    /// The mean joint confidence is at least [`COVERAGE_GOOD`].
    Good,
    /// Between [`COVERAGE_POOR`] and [`COVERAGE_GOOD`].
    Partial,
    /// Below [`COVERAGE_POOR`].
    Poor,
}

/// The interval's mean joint confidence at or above which the performer is well covered.
pub const COVERAGE_GOOD: f32 = 0.85;
/// Below this the performer is poorly covered.
pub const COVERAGE_POOR: f32 = 0.65;
/// [`Coverage::after`] leaves a coverage only when the mean is this far past the threshold,
/// so a performer standing at a threshold is not said to change every interval.
pub const COVERAGE_HYSTERESIS: f32 = 0.03;

impl Coverage {
    /// The coverage of an interval's mean joint confidence (`None`: nothing refined).
    pub fn of(mean_joint_confidence: Option<f32>) -> Self {
        match mean_joint_confidence {
            None => Self::Unknown,
            Some(c) if !c.is_finite() => Self::Unknown,
            Some(c) if c >= COVERAGE_GOOD => Self::Good,
            Some(c) if c >= COVERAGE_POOR => Self::Partial,
            Some(_) => Self::Poor,
        }
    }

    /// The coverage after an interval of `mean_joint_confidence`, coming from `self`: as
    /// [`Coverage::of`], except that a change to a better or a worse coverage needs the mean
    /// [`COVERAGE_HYSTERESIS`] past the threshold between them.
    pub fn after(self, mean_joint_confidence: Option<f32>) -> Self {
        let now = Self::of(mean_joint_confidence);
        let (Some(c), true) = (mean_joint_confidence, self != Self::Unknown) else {
            return now;
        };
        let rank = |v: Self| match v {
            Self::Poor => 0,
            Self::Partial => 1,
            _ => 2,
        };
        let shifted = if rank(now) > rank(self) {
            c - COVERAGE_HYSTERESIS
        } else if rank(now) < rank(self) {
            c + COVERAGE_HYSTERESIS
        } else {
            return now;
        };
        // Moved past the threshold by the margin: as far as the shifted mean says, and at
        // least not back beyond where it came from.
        let moved = Self::of(Some(shifted));
        if rank(moved) == rank(self) {
            self
        } else {
            moved
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Unknown => "unknown",
            Self::Good => "good",
            Self::Partial => "partial",
            Self::Poor => "poor",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_follows_the_mean_joint_confidence() {
        let of = |c: Option<f32>| Coverage::of(c).as_str();
        assert_eq!(
            [
                None,
                Some(f32::NAN),
                Some(0.95),
                Some(COVERAGE_GOOD),
                Some(0.7),
                Some(0.3)
            ]
            .map(of),
            ["unknown", "unknown", "good", "good", "partial", "poor"]
        );
        assert_eq!(Coverage::of(Some(COVERAGE_POOR)), Coverage::Partial);
        assert_eq!(Coverage::of(Some(COVERAGE_POOR - 0.01)), Coverage::Poor);
        // Once judged, a change needs the margin past the threshold.
        let h = COVERAGE_HYSTERESIS;
        let good = Coverage::Good;
        assert_eq!(good.after(Some(COVERAGE_GOOD - h / 2.0)), Coverage::Good);
        assert_eq!(good.after(Some(COVERAGE_GOOD - 2.0 * h)), Coverage::Partial);
        assert_eq!(good.after(Some(0.3)), Coverage::Poor);
        let partial = Coverage::Partial;
        assert_eq!(
            partial.after(Some(COVERAGE_GOOD + h / 2.0)),
            Coverage::Partial
        );
        assert_eq!(partial.after(Some(COVERAGE_GOOD + 2.0 * h)), Coverage::Good);
        assert_eq!(
            partial.after(Some(COVERAGE_POOR - h / 2.0)),
            Coverage::Partial
        );
        assert_eq!(partial.after(Some(COVERAGE_POOR - 2.0 * h)), Coverage::Poor);
        assert_eq!(
            Coverage::Poor.after(Some(COVERAGE_POOR + h / 2.0)),
            Coverage::Poor
        );
        // From poor straight to good when the mean is far up.
        assert_eq!(Coverage::Poor.after(Some(0.95)), Coverage::Good);
        assert_eq!(Coverage::Poor.after(Some(COVERAGE_GOOD)), Coverage::Partial);
        // Nothing refined: unknown, whatever came before; from unknown, no margin.
        assert_eq!(good.after(None), Coverage::Unknown);
        assert_eq!(Coverage::Unknown.after(Some(COVERAGE_GOOD)), Coverage::Good);
    }

    fn healthy() -> IntervalCounts {
        IntervalCounts {
            frame_sets: 30,
            cameras: 4,
            delivered: [30, 30, 30, 30, 0, 0, 0, 0],
            calibrated: true,
            camera_moved: false,
            model_calls: 30,
            model_failures: 0,
            dropped: 0,
        }
    }

    #[test]
    fn every_camera_delivering_calibrated_and_solving_is_ok() {
        assert_eq!(assess(&healthy()), (Health::Ok, 0));
    }

    #[test]
    fn a_camera_under_ninety_percent_degrades() {
        let mut c = healthy();
        c.delivered[2] = 27; // exactly 90 %: still ok
        assert_eq!(assess(&c).0, Health::Ok);
        c.delivered[2] = 26;
        assert_eq!(assess(&c), (Health::Degraded, CAMERA_MISSING));
    }

    #[test]
    fn no_camera_or_no_working_model_is_an_error() {
        let mut c = healthy();
        c.delivered = [0; 8];
        assert_eq!(assess(&c), (Health::Error, NO_CAMERA));
        let mut c = healthy();
        c.model_failures = 30;
        assert_eq!(assess(&c), (Health::Error, MODEL_DOWN));
        c.model_failures = 3;
        assert_eq!(assess(&c), (Health::Degraded, MODEL_FAILING));
    }

    #[test]
    fn uncalibrated_moved_and_behind_degrade_with_their_reasons() {
        let mut c = healthy();
        c.calibrated = false;
        c.camera_moved = true;
        c.dropped = 4;
        assert_eq!(
            assess(&c),
            (
                Health::Degraded,
                UNCALIBRATED | CAMERA_MOVED | FALLING_BEHIND
            )
        );
        c.dropped = 3; // 10 %: not behind
        assert_eq!(assess(&c).1, UNCALIBRATED | CAMERA_MOVED);
    }

    #[test]
    fn an_empty_interval_judges_no_camera() {
        let c = IntervalCounts {
            cameras: 4,
            calibrated: true,
            ..IntervalCounts::default()
        };
        assert_eq!(assess(&c), (Health::Ok, 0));
    }

    #[test]
    fn the_led_patterns_differ_per_state() {
        let lit = |h: Health| (0..1000).filter(|&ms| led_on(h, ms)).count();
        assert_eq!(lit(Health::Ok), 1000);
        assert_eq!(lit(Health::Degraded), 500);
        assert_eq!(lit(Health::Starting), 100);
        assert_eq!(lit(Health::Error), 500);
        // Error blinks five times a second, degraded once.
        let edges = |h: Health| {
            (1..1000)
                .filter(|&ms| led_on(h, ms) && !led_on(h, ms - 1))
                .count()
        };
        assert_eq!(edges(Health::Error), 4); // plus the one at 0 ms
        assert_eq!(edges(Health::Degraded), 0);
        assert_eq!(Health::from_u8(Health::Degraded as u8), Health::Degraded);
        assert_eq!(Health::from_u8(200), Health::Error);
    }
}
