//! Headless behaviour: the box's health once per status interval with one log line per
//! change (never per frame), the status LED's thread, and what SIGHUP may change while the
//! box runs.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::time::{Duration, Instant};

use democap_core::health::{Health, IntervalCounts, REASON_NAMES, assess};
use democap_core::ports::StatusLed;

/// The reasons' names, comma-separated ("" for none).
pub fn reason_names(reasons: u16) -> Vec<&'static str> {
    REASON_NAMES
        .iter()
        .filter(|(bit, _)| reasons & bit != 0)
        .map(|(_, name)| *name)
        .collect()
}

/// Tracks the state and each camera's state; says each change once.
#[derive(Debug)]
pub struct HealthMonitor {
    /// Read by the LED thread.
    pub state: Arc<AtomicU8>,
    health: Health,
    reasons: u16,
    cameras: Vec<&'static str>,
    /// Every line said, in order (the run report keeps them for tests).
    pub said: Vec<String>,
}

impl HealthMonitor {
    pub fn new(cameras: usize) -> Self {
        Self {
            state: Arc::new(AtomicU8::new(Health::Starting as u8)),
            health: Health::Starting,
            reasons: 0,
            cameras: vec!["starting"; cameras],
            said: Vec::new(),
        }
    }

    pub fn health(&self) -> Health {
        self.health
    }

    pub fn reasons(&self) -> u16 {
        self.reasons
    }

    /// Says one event line (a camera lost or rejoining) on stderr, and keeps it.
    pub fn say(&mut self, line: String) {
        eprintln!("democap: {line}");
        self.said.push(line);
    }

    /// Judges one interval; `camera_names[slot]` names each camera, `lost[slot]` says it is
    /// gone from the bus (waiting to rejoin). Returns the lines said (empty when nothing
    /// changed), each already written to stderr.
    pub fn update(
        &mut self,
        counts: &IntervalCounts,
        camera_names: &[String],
        lost: &[bool],
    ) -> Vec<String> {
        let mut lines = Vec::new();
        if counts.frame_sets > 0 {
            for (slot, state) in self.cameras.iter_mut().enumerate().take(8) {
                let delivered = counts.delivered[slot];
                let now = if lost.get(slot).copied().unwrap_or(false) {
                    "lost"
                } else if delivered == 0 {
                    "missing"
                } else if delivered * 10 < counts.frame_sets * 9 {
                    "intermittent"
                } else {
                    "streaming"
                };
                if now != *state {
                    let name = camera_names.get(slot).map_or("?", String::as_str);
                    lines.push(format!(
                        "camera {slot} ({name}): {state} -> {now} ({delivered} of {} frame sets)",
                        counts.frame_sets
                    ));
                    *state = now;
                }
            }
        }
        let (health, reasons) = assess(counts);
        if health != self.health || reasons != self.reasons {
            let why = reason_names(reasons);
            lines.push(format!(
                "state {} -> {}{}",
                self.health.as_str(),
                health.as_str(),
                if why.is_empty() {
                    String::new()
                } else {
                    format!(" ({})", why.join(", "))
                }
            ));
            self.health = health;
            self.reasons = reasons;
            self.state.store(health as u8, Ordering::Relaxed);
        }
        for l in &lines {
            eprintln!("democap: {l}");
        }
        self.said.extend(lines.iter().cloned());
        lines
    }
}

/// How often the LED thread looks at the state (the patterns' shortest phase is 100 ms).
pub const LED_TICK: Duration = Duration::from_millis(20);

/// Runs the status LED on a thread of its own until `stop`: the pattern of the state in
/// `state` (`democap_core::health::led_on`), switching the line only when it changes. A
/// failing LED is reported once and left alone; it never stops the capture.
pub fn spawn_led<L>(
    mut led: L,
    state: Arc<AtomicU8>,
    stop: Arc<AtomicBool>,
) -> std::io::Result<std::thread::JoinHandle<()>>
where
    L: StatusLed + Send + 'static,
{
    std::thread::Builder::new()
        .name("democap-led".into())
        .spawn(move || {
            let start = Instant::now();
            let mut lit = None;
            while !stop.load(Ordering::Relaxed) {
                let health = Health::from_u8(state.load(Ordering::Relaxed));
                let on = democap_core::health::led_on(health, start.elapsed().as_millis() as u64);
                if lit != Some(on) {
                    if let Err(e) = led.set(on) {
                        eprintln!("democap: status LED: {e}; the LED is left as it is");
                        return;
                    }
                    lit = Some(on);
                }
                std::thread::sleep(LED_TICK);
            }
            let _ = led.set(false);
        })
}

/// Where the status LED is: `off`, `sim` (the simulated LED, shown in `/status`), or
/// `LABEL:LINE`, a line of the GPIO chip with that label (`gpiodetect` lists them).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LedChoice {
    Off,
    Sim,
    Gpio { chip_label: String, line: u32 },
}

impl LedChoice {
    pub fn parse(value: &str) -> Result<Self, String> {
        match value {
            "off" => Ok(Self::Off),
            "sim" => Ok(Self::Sim),
            v => {
                let Some((label, line)) = v.rsplit_once(':') else {
                    return Err(format!(
                        "status LED {v:?}: expected off, sim or CHIP_LABEL:LINE (e.g. pinctrl-rp1:17)"
                    ));
                };
                let line = line
                    .parse::<u32>()
                    .map_err(|_| format!("status LED {v:?}: line {line:?} is not a line number"))?;
                if label.is_empty() {
                    return Err(format!("status LED {v:?}: the chip label is empty"));
                }
                Ok(Self::Gpio {
                    chip_label: label.to_string(),
                    line,
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use democap_core::health::{CAMERA_MISSING, UNCALIBRATED};

    fn counts(delivered: [u64; 4]) -> IntervalCounts {
        let mut d = [0; 8];
        d[..4].copy_from_slice(&delivered);
        IntervalCounts {
            frame_sets: 30,
            cameras: 4,
            delivered: d,
            calibrated: true,
            ..IntervalCounts::default()
        }
    }

    #[test]
    fn each_change_is_said_once() {
        let names: Vec<String> = (0..4).map(|i| format!("cam{i}")).collect();
        let mut m = HealthMonitor::new(4);
        let first = m.update(&counts([30; 4]), &names, &[]);
        assert_eq!(first.len(), 5, "{first:?}"); // four cameras and the state
        assert_eq!(first[4], "state starting -> ok");
        assert!(m.update(&counts([30; 4]), &names, &[]).is_empty());
        let lost = m.update(&counts([30, 30, 0, 30]), &names, &[]);
        assert_eq!(
            lost,
            [
                "camera 2 (cam2): streaming -> missing (0 of 30 frame sets)",
                "state ok -> degraded (camera missing)"
            ]
        );
        assert_eq!(m.health(), Health::Degraded);
        assert_eq!(m.reasons(), CAMERA_MISSING);
        assert_eq!(m.state.load(Ordering::Relaxed), Health::Degraded as u8);
        assert!(m.update(&counts([30, 30, 0, 30]), &names, &[]).is_empty());
        let mut c = counts([30, 30, 0, 30]);
        c.calibrated = false;
        let more = m.update(&c, &names, &[]);
        assert_eq!(
            more,
            ["state degraded -> degraded (camera missing, uncalibrated)"]
        );
        assert_eq!(m.reasons(), CAMERA_MISSING | UNCALIBRATED);
        assert_eq!(m.said.len(), 8);
        // Gone from the bus is said as lost, not as missing.
        let gone = m.update(&c, &names, &[false, false, true, false]);
        assert_eq!(
            gone,
            ["camera 2 (cam2): missing -> lost (0 of 30 frame sets)"]
        );
    }

    #[test]
    fn led_choices_parse_or_name_the_problem() {
        assert_eq!(LedChoice::parse("off").unwrap(), LedChoice::Off);
        assert_eq!(LedChoice::parse("sim").unwrap(), LedChoice::Sim);
        assert_eq!(
            LedChoice::parse("pinctrl-rp1:17").unwrap(),
            LedChoice::Gpio {
                chip_label: "pinctrl-rp1".into(),
                line: 17
            }
        );
        assert!(
            LedChoice::parse("pinctrl-rp1")
                .unwrap_err()
                .contains("CHIP_LABEL:LINE")
        );
        assert!(
            LedChoice::parse("chip:x")
                .unwrap_err()
                .contains("not a line number")
        );
        assert!(LedChoice::parse(":3").unwrap_err().contains("empty"));
    }

    #[test]
    fn the_led_thread_shows_the_state_pattern() {
        let led = democap_sim::SimLed::new();
        let record = led.record();
        let state = Arc::new(AtomicU8::new(Health::Ok as u8));
        let stop = Arc::new(AtomicBool::new(false));
        let t = spawn_led(led, state.clone(), stop.clone()).unwrap();
        // Ok: lit once, steady (given time to start on a loaded machine).
        let until = std::time::Instant::now() + Duration::from_secs(5);
        while record.rising_edges.load(Ordering::Relaxed) == 0 && std::time::Instant::now() < until
        {
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_millis(300));
        assert_eq!(record.rising_edges.load(Ordering::Relaxed), 1);
        assert!(record.on.load(Ordering::Relaxed));
        state.store(Health::Error as u8, Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(1000));
        stop.store(true, Ordering::Relaxed);
        t.join().unwrap();
        // Error blinks at 5 Hz: about five more rising edges in a second (loose bounds for a
        // loaded machine; a steady or 1 Hz LED gives 0 or 1).
        let edges = record.rising_edges.load(Ordering::Relaxed) - 1;
        assert!((2..=8).contains(&edges), "{edges} rising edges");
        assert!(!record.on.load(Ordering::Relaxed), "left lit after stop");
    }
}
