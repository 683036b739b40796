//! The real rig: the D415s on the bus brought up (`board::bringup`: nodes, hardware
//! monitor, identity, factory calibration, slave sync, marker controls, streams), and the
//! hot-plug thread that brings a lost camera back into its slot: when a camera that was lost
//! arrives again on its USB port, it is configured from scratch and sent down the slot's
//! rejoin channel; its capture thread picks it up without a restart. The board profile's
//! GPIO trigger is picked in `run`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use democap_board::bringup::{Mode, Streaming, bring_up};
use democap_board::d415::Device;
use democap_board::usb::{BusChange, BusWatcher, UsbCamera};
use democap_board::v4l2::controls::MarkerSettings;

use crate::capture::{Camera, CameraCounters, Rejoin};

/// The camera mode and marker settings of a real rig (`[rig] camera_mode`, defaults).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CameraSetup {
    pub mode: Mode,
    pub settings: MarkerSettings,
}

impl CameraSetup {
    /// `WIDTHxHEIGHT@FPS`, e.g. `848x480@90`.
    pub fn parse(mode: &str) -> Result<Self, String> {
        let bad = || format!("camera mode {mode:?}: expected WIDTHxHEIGHT@FPS, e.g. 848x480@90");
        let (size, fps) = mode.split_once('@').ok_or_else(bad)?;
        let (w, h) = size.split_once('x').ok_or_else(bad)?;
        let mode = Mode {
            width: w.parse().map_err(|_| bad())?,
            height: h.parse().map_err(|_| bad())?,
            fps: fps.parse().map_err(|_| bad())?,
        };
        mode.validate()?;
        Ok(Self {
            mode,
            // A short exposure against motion blur, the laser on for depth on the suit.
            settings: MarkerSettings {
                exposure_micros: 1000,
                laser_power_mw: 150,
                gain: 16,
            },
        })
    }
}

/// Every camera on the bus brought up, in port order; those that fail are named.
pub fn bring_up_all(
    on_bus: &[UsbCamera],
    setup: &CameraSetup,
) -> (Vec<(UsbCamera, Streaming)>, Vec<String>) {
    let mut up = Vec::new();
    let mut failed = Vec::new();
    for usb in on_bus {
        let id = up.len() as u8;
        let mut device = Device::arrived(&usb.port_path);
        match bring_up(id, usb, &mut device, setup.mode, &setup.settings) {
            Ok(s) => {
                eprintln!(
                    "democap: camera {id} at port {} (serial {}): {}, over {}",
                    usb.port_path,
                    usb.serial,
                    device.log.get(1).map_or("configured", String::as_str),
                    s.transport
                );
                up.push((usb.clone(), s));
            }
            Err(e) => failed.push(format!("port {} serial {}: {e}", usb.port_path, usb.serial)),
        }
    }
    (up, failed)
}

/// The hot-plug thread's view of one slot.
#[derive(Debug)]
pub struct Slot<C> {
    pub port_path: String,
    pub rejoin: std::sync::mpsc::Sender<C>,
    pub counters: Arc<CameraCounters>,
}

/// Pairs each slot's port with its channel and counters.
pub fn slots<C>(
    ports: Vec<String>,
    rejoin: Rejoin<C>,
    counters: &[Arc<CameraCounters>],
) -> Vec<Slot<C>> {
    ports
        .into_iter()
        .zip(rejoin)
        .zip(counters.iter().cloned())
        .map(|((port_path, rejoin), counters)| Slot {
            port_path,
            rejoin,
            counters,
        })
        .collect()
}

/// How long an arrival waits for its slot's thread to notice the loss (its next frame
/// times out within two frame periods).
const LOSS_NOTICE: Duration = Duration::from_secs(2);

/// Watches the bus; a camera that arrives on the port of a lost slot is brought up with
/// `bring` and sent to its slot. Each event is said on stderr and kept in `said`.
pub fn spawn_rejoin<C, F>(
    mut watcher: BusWatcher,
    slots: Vec<Slot<C>>,
    mut bring: F,
    stop: Arc<AtomicBool>,
    said: Arc<Mutex<Vec<String>>>,
) -> std::io::Result<std::thread::JoinHandle<()>>
where
    C: Camera,
    F: FnMut(usize, &UsbCamera) -> Result<C, String> + Send + 'static,
{
    // The cameras present now are the slots' own: only later arrivals are news.
    let _ = watcher.check();
    std::thread::Builder::new()
        .name("democap-hotplug".into())
        .spawn(move || {
            let say = |line: String| {
                eprintln!("democap: {line}");
                if let Ok(mut s) = said.lock() {
                    s.push(line);
                }
            };
            say(format!("watching the bus for cameras ({})", watcher.mode));
            while !stop.load(Ordering::Relaxed) {
                for change in watcher.changes() {
                    match change {
                        BusChange::Left { port_path } => {
                            if let Some(i) = slots.iter().position(|s| s.port_path == port_path) {
                                say(format!("camera {i} at port {port_path}: left the bus"));
                            }
                        }
                        BusChange::Arrived(usb) => {
                            let Some(i) = slots.iter().position(|s| s.port_path == usb.port_path)
                            else {
                                say(format!(
                                    "a D415 arrived at port {} (serial {}), which is no slot of \
                                     this rig: restart democap to add it",
                                    usb.port_path, usb.serial
                                ));
                                continue;
                            };
                            let slot = &slots[i];
                            let waited = Instant::now();
                            while !slot.counters.lost.load(Ordering::Acquire)
                                && waited.elapsed() < LOSS_NOTICE
                                && !stop.load(Ordering::Relaxed)
                            {
                                std::thread::sleep(Duration::from_millis(10));
                            }
                            if !slot.counters.lost.load(Ordering::Acquire) {
                                say(format!(
                                    "camera {i} at port {}: arrived, but its slot is still \
                                     streaming; left as it is",
                                    usb.port_path
                                ));
                                continue;
                            }
                            match bring(i, &usb) {
                                Ok(cam) => {
                                    if slot.rejoin.send(cam).is_ok() {
                                        say(format!(
                                            "camera {i} at port {}: back (serial {}), \
                                             reconfigured, rejoining",
                                            usb.port_path, usb.serial
                                        ));
                                    }
                                }
                                Err(e) => say(format!(
                                    "camera {i} at port {}: back, but cannot be brought up: \
                                     {e}; tried again when it next arrives",
                                    usb.port_path
                                )),
                            }
                        }
                    }
                }
            }
        })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::panic)]
    use super::*;

    #[test]
    fn camera_modes_parse_or_name_the_problem() {
        let s = CameraSetup::parse("848x480@90").unwrap();
        assert_eq!(
            s.mode,
            Mode {
                width: 848,
                height: 480,
                fps: 90
            }
        );
        assert!(
            CameraSetup::parse("848x480")
                .unwrap_err()
                .contains("WIDTHxHEIGHT@FPS")
        );
        assert!(
            CameraSetup::parse("1280x720@90")
                .unwrap_err()
                .contains("not a D415 depth mode")
        );
    }
}
