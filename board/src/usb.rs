//! Finding the D415s through sysfs (no device is claimed): each camera's stable USB port path
//! (camera numbering), ASIC serial, link speed, and its V4L2 nodes (`videoN` under the
//! camera's interface 0 carry depth and IR; interface 3 carries RGB).

use std::path::{Path, PathBuf};

use democap_core::d415::{PRODUCT_ID, VENDOR_ID};

/// One D415 on the bus.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UsbCamera {
    /// The sysfs name of the device (bus-port.port...), stable per physical port.
    pub port_path: String,
    /// The USB iSerialNumber: the ASIC serial.
    pub serial: String,
    /// Link speed in Mbit/s (5000 and up is USB 3).
    pub speed_mbps: u32,
    /// `/dev/videoN` nodes of the depth/IR function (interface 0), sorted.
    pub depth_nodes: Vec<String>,
}

impl UsbCamera {
    pub fn is_usb3(&self) -> bool {
        self.speed_mbps >= 5000
    }
}

fn read_trim(p: &Path) -> Option<String> {
    std::fs::read_to_string(p)
        .ok()
        .map(|s| s.trim().to_string())
}

/// The D415s under `sysfs` (normally `/sys`), sorted by port path. A missing or unreadable
/// sysfs gives an empty list, not an error: no cameras.
pub fn enumerate(sysfs: &Path) -> Vec<UsbCamera> {
    let devices = sysfs.join("bus/usb/devices");
    let Ok(entries) = std::fs::read_dir(&devices) else {
        return Vec::new();
    };
    let vid = format!("{VENDOR_ID:04x}");
    let pid = format!("{PRODUCT_ID:04x}");
    let mut cams: Vec<UsbCamera> = entries
        .flatten()
        .filter_map(|e| {
            let dir = e.path();
            let name = e.file_name().to_string_lossy().to_string();
            if name.contains(':') {
                return None; // an interface, not a device
            }
            if read_trim(&dir.join("idVendor"))? != vid || read_trim(&dir.join("idProduct"))? != pid
            {
                return None;
            }
            Some(UsbCamera {
                serial: read_trim(&dir.join("serial")).unwrap_or_default(),
                speed_mbps: read_trim(&dir.join("speed"))
                    .and_then(|s| s.parse::<f64>().ok())
                    .unwrap_or(0.0) as u32,
                depth_nodes: video_nodes(&dir.join(format!("{name}:1.0"))),
                port_path: name,
            })
        })
        .collect();
    cams.sort_by(|a, b| a.port_path.cmp(&b.port_path));
    cams
}

fn video_nodes(interface: &Path) -> Vec<String> {
    let mut nodes: Vec<String> = std::fs::read_dir(interface.join("video4linux"))
        .map(|rd| {
            rd.flatten()
                .map(|e| format!("/dev/{}", e.file_name().to_string_lossy()))
                .collect()
        })
        .unwrap_or_default();
    nodes.sort();
    nodes
}

/// Where sysfs is (overridable for tests and containers with `DEMOCAP_SYSFS`).
pub fn sysfs_root() -> PathBuf {
    std::env::var_os("DEMOCAP_SYSFS").map_or_else(|| PathBuf::from("/sys"), PathBuf::from)
}

/// The link speed rusb reports, in Mbit/s.
fn speed_mbps(speed: rusb::Speed) -> u32 {
    match speed {
        rusb::Speed::Low => 1,
        rusb::Speed::Full => 12,
        rusb::Speed::High => 480,
        rusb::Speed::Super => 5000,
        rusb::Speed::SuperPlus => 10000,
        _ => 0,
    }
}

/// The sysfs name of a USB device from its bus and port chain: `2-1.3` (bus 2, root port 1,
/// hub port 3), the same as `/sys/bus/usb/devices/2-1.3`.
pub fn port_path(bus: u8, ports: &[u8]) -> String {
    let chain: Vec<String> = ports.iter().map(|p| p.to_string()).collect();
    format!("{bus}-{}", chain.join("."))
}

/// The D415s libusb sees, with port path, speed and (when the device may be opened) the
/// serial; video nodes come from sysfs under `sysfs`. An error names what libusb refused.
pub fn enumerate_rusb(sysfs: &Path) -> Result<Vec<UsbCamera>, String> {
    let list = usb_devices()?;
    let mut cams = Vec::new();
    for device in list.iter() {
        let Ok(desc) = device.device_descriptor() else {
            continue;
        };
        if desc.vendor_id() != VENDOR_ID || desc.product_id() != PRODUCT_ID {
            continue;
        }
        let ports = device.port_numbers().unwrap_or_default();
        let port_path = port_path(device.bus_number(), &ports);
        let serial = device
            .open()
            .and_then(|h| h.read_serial_number_string_ascii(&desc))
            .or_else(|_| {
                // Not openable (permissions): sysfs still has it.
                read_trim(
                    &sysfs
                        .join("bus/usb/devices")
                        .join(&port_path)
                        .join("serial"),
                )
                .ok_or(rusb::Error::Access)
            })
            .unwrap_or_default();
        cams.push(UsbCamera {
            depth_nodes: video_nodes(
                &sysfs
                    .join("bus/usb/devices")
                    .join(&port_path)
                    .join(format!("{port_path}:1.0")),
            ),
            serial,
            speed_mbps: speed_mbps(device.speed()),
            port_path,
        });
    }
    cams.sort_by(|a, b| a.port_path.cmp(&b.port_path));
    Ok(cams)
}

/// The device list through a context of our own: rusb's global context panics when libusb
/// cannot start (a container without `/dev/bus/usb`); this says why instead.
fn usb_devices() -> Result<rusb::DeviceList<rusb::Context>, String> {
    use rusb::UsbContext;
    let context = rusb::Context::new().map_err(|e| format!("libusb cannot start: {e}"))?;
    context
        .devices()
        .map_err(|e| format!("libusb cannot list USB devices: {e}"))
}

/// libusb can report arrivals and departures as events on this system.
pub fn has_hotplug() -> bool {
    rusb::has_hotplug()
}

/// The vendor interface that carries hardware-monitor commands.
pub const HWM_INTERFACE: u8 = 5;

/// HWM over the bulk endpoints of interface 5 (claimed with rusb; uvcvideo keeps 0 to 4).
#[derive(Debug)]
pub struct BulkTransport {
    handle: rusb::DeviceHandle<rusb::Context>,
    endpoint_out: u8,
    endpoint_in: u8,
    timeout: std::time::Duration,
}

fn transport_error(e: rusb::Error) -> crate::d415::TransportError {
    use crate::d415::TransportError;
    match e {
        rusb::Error::NoDevice => TransportError::Disconnected,
        rusb::Error::Timeout => TransportError::Timeout,
        rusb::Error::Busy => TransportError::Other(
            "interface 5 is claimed by another program (librealsense?)".into(),
        ),
        rusb::Error::Access => TransportError::Other(
            "no permission for the USB device (udev rule for 8086:0ad3, plugdev group)".into(),
        ),
        other => TransportError::Other(other.to_string()),
    }
}

impl BulkTransport {
    /// Opens the D415 at `port_path` and claims interface 5.
    pub fn open(port_path: &str) -> Result<Self, String> {
        Self::open_interface(port_path, HWM_INTERFACE)
    }

    /// Opens the device at `port_path` and claims the bulk pair of `interface` (interface 5
    /// on a D415; tests use an emulated device's own).
    pub fn open_interface(port_path: &str, interface_number: u8) -> Result<Self, String> {
        let list = usb_devices()?;
        let device = list
            .iter()
            .find(|d| port_path_of(d).as_deref() == Some(port_path))
            .ok_or_else(|| format!("no USB device at port {port_path}"))?;
        let config = device
            .active_config_descriptor()
            .map_err(|e| format!("{port_path}: configuration descriptor: {e}"))?;
        let mut endpoints = (None, None);
        for interface in config
            .interfaces()
            .filter(|i| i.number() == interface_number)
        {
            for alt in interface.descriptors() {
                for ep in alt.endpoint_descriptors() {
                    if ep.transfer_type() != rusb::TransferType::Bulk {
                        continue;
                    }
                    match ep.direction() {
                        rusb::Direction::Out => endpoints.0 = Some(ep.address()),
                        rusb::Direction::In => endpoints.1 = Some(ep.address()),
                    }
                }
            }
        }
        let (Some(endpoint_out), Some(endpoint_in)) = endpoints else {
            return Err(format!(
                "{port_path}: interface {interface_number} has no bulk endpoint pair (not a \
                 D415, or firmware in recovery mode)"
            ));
        };
        let handle = device.open().map_err(|e| {
            format!(
                "{port_path}: open: {}",
                TransportErrorText(transport_error(e))
            )
        })?;
        handle.claim_interface(interface_number).map_err(|e| {
            format!(
                "{port_path}: claim interface {interface_number}: {}",
                TransportErrorText(transport_error(e))
            )
        })?;
        Ok(Self {
            handle,
            endpoint_out,
            endpoint_in,
            timeout: std::time::Duration::from_millis(1000),
        })
    }
}

struct TransportErrorText(crate::d415::TransportError);

impl std::fmt::Display for TransportErrorText {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        use crate::d415::TransportError;
        match &self.0 {
            TransportError::Disconnected => f.write_str("device gone"),
            TransportError::Timeout => f.write_str("timeout"),
            TransportError::Other(m) => f.write_str(m),
        }
    }
}

fn port_path_of(d: &rusb::Device<rusb::Context>) -> Option<String> {
    Some(port_path(d.bus_number(), &d.port_numbers().ok()?))
}

impl crate::d415::HwmTransport for BulkTransport {
    fn exchange(
        &mut self,
        request: &[u8],
        reply: &mut [u8],
    ) -> Result<usize, crate::d415::TransportError> {
        self.handle
            .write_bulk(self.endpoint_out, request, self.timeout)
            .map_err(transport_error)?;
        self.handle
            .read_bulk(self.endpoint_in, reply, self.timeout)
            .map_err(transport_error)
    }
}

/// A camera arriving on or leaving the bus.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BusChange {
    Arrived(UsbCamera),
    Left { port_path: String },
}

/// What changed between two enumerations (by port path; a camera whose serial changed on
/// the same port left and another arrived).
pub fn diff(before: &[UsbCamera], now: &[UsbCamera]) -> Vec<BusChange> {
    let mut changes = Vec::new();
    for b in before {
        if !now
            .iter()
            .any(|n| n.port_path == b.port_path && n.serial == b.serial)
        {
            changes.push(BusChange::Left {
                port_path: b.port_path.clone(),
            });
        }
    }
    for n in now {
        if !before
            .iter()
            .any(|b| b.port_path == n.port_path && b.serial == n.serial)
        {
            changes.push(BusChange::Arrived(n.clone()));
        }
    }
    changes
}

/// Watches the bus for D415s coming and going. With libusb hot-plug support
/// (`rusb::has_hotplug`) a callback wakes the watcher at once; without it (or when the
/// callback cannot be registered) it polls sysfs every `poll_every`. Either way the changes
/// are computed by [`diff`] against the previous sysfs enumeration, so both paths report
/// the same thing.
#[derive(Debug)]
pub struct BusWatcher {
    sysfs: PathBuf,
    known: Vec<UsbCamera>,
    poll_every: std::time::Duration,
    woken: Option<std::sync::mpsc::Receiver<()>>,
    /// How the watcher learns of changes: "libusb hot-plug" or "polling sysfs".
    pub mode: &'static str,
    _hotplug: Option<HotplugThread>,
}

struct HotplugThread {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl std::fmt::Debug for HotplugThread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("HotplugThread")
    }
}

impl Drop for HotplugThread {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Wake(std::sync::mpsc::Sender<()>);

impl<T: rusb::UsbContext> rusb::Hotplug<T> for Wake {
    fn device_arrived(&mut self, _device: rusb::Device<T>) {
        let _ = self.0.send(());
    }
    fn device_left(&mut self, _device: rusb::Device<T>) {
        let _ = self.0.send(());
    }
}

fn start_hotplug(tx: std::sync::mpsc::Sender<()>) -> Result<HotplugThread, String> {
    use rusb::UsbContext;
    if !rusb::has_hotplug() {
        return Err("this libusb has no hot-plug support".into());
    }
    let context = rusb::Context::new().map_err(|e| format!("libusb: {e}"))?;
    let registration: rusb::Registration<rusb::Context> = rusb::HotplugBuilder::new()
        .vendor_id(VENDOR_ID)
        .product_id(PRODUCT_ID)
        .enumerate(false)
        .register(&context, Box::new(Wake(tx)))
        .map_err(|e| format!("libusb hot-plug registration: {e}"))?;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let s = stop.clone();
    let thread = std::thread::Builder::new()
        .name("democap-usb".into())
        .spawn(move || {
            let _registration = registration;
            while !s.load(std::sync::atomic::Ordering::Relaxed) {
                let _ = context.handle_events(Some(std::time::Duration::from_millis(200)));
            }
        })
        .map_err(|e| format!("cannot start the USB event thread: {e}"))?;
    Ok(HotplugThread {
        stop,
        thread: Some(thread),
    })
}

impl BusWatcher {
    /// Starts from an empty bus, so the first [`BusWatcher::changes`] reports every camera
    /// present as arrived. `hotplug = false` forces polling.
    pub fn new(sysfs: &Path, poll_every: std::time::Duration, hotplug: bool) -> Self {
        let (tx, rx) = std::sync::mpsc::channel();
        let thread = if hotplug {
            start_hotplug(tx).ok()
        } else {
            None
        };
        Self {
            sysfs: sysfs.to_path_buf(),
            known: Vec::new(),
            poll_every,
            mode: if thread.is_some() {
                "libusb hot-plug"
            } else {
                "polling sysfs"
            },
            woken: thread.as_ref().map(|_| rx),
            _hotplug: thread,
        }
    }

    /// Waits at most `poll_every` (less when libusb wakes it) and reports what changed.
    pub fn changes(&mut self) -> Vec<BusChange> {
        match &self.woken {
            Some(rx) => {
                let _ = rx.recv_timeout(self.poll_every);
                // Let udev create the nodes of a new camera before looking.
                while rx.try_recv().is_ok() {}
            }
            None => std::thread::sleep(self.poll_every),
        }
        self.check()
    }

    /// Reports what changed since the last look, without waiting.
    pub fn check(&mut self) -> Vec<BusChange> {
        let now = enumerate(&self.sysfs);
        let changes = diff(&self.known, &now);
        self.known = now;
        changes
    }

    pub fn cameras(&self) -> &[UsbCamera] {
        &self.known
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::panic)]
    use super::*;

    /// A fake sysfs with D415s at the given (port, serial).
    fn plug(root: &Path, port: &str, serial: &str, speed: &str, node: Option<&str>) {
        let d = root.join("bus/usb/devices").join(port);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("idVendor"), "8086\n").unwrap();
        std::fs::write(d.join("idProduct"), "0ad3\n").unwrap();
        std::fs::write(d.join("serial"), format!("{serial}\n")).unwrap();
        std::fs::write(d.join("speed"), format!("{speed}\n")).unwrap();
        if let Some(n) = node {
            std::fs::create_dir_all(d.join(format!("{port}:1.0/video4linux/{n}"))).unwrap();
        }
    }

    #[test]
    fn port_paths_are_sysfs_names() {
        assert_eq!(port_path(2, &[1, 3]), "2-1.3");
        assert_eq!(port_path(4, &[2]), "4-2");
    }

    #[test]
    fn the_watcher_reports_arrival_departure_and_return() {
        let t = std::env::temp_dir().join(format!("democap-bus-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&t);
        plug(&t, "2-1", "843112070001", "5000", Some("video0"));
        // A hub and a non-camera device are ignored.
        let other = t.join("bus/usb/devices/1-1");
        std::fs::create_dir_all(&other).unwrap();
        std::fs::write(other.join("idVendor"), "1d6b\n").unwrap();
        std::fs::write(other.join("idProduct"), "0003\n").unwrap();
        let mut w = BusWatcher::new(&t, std::time::Duration::from_millis(1), false);
        assert_eq!(w.mode, "polling sysfs");
        let first = w.check();
        assert_eq!(first.len(), 1);
        let BusChange::Arrived(cam) = &first[0] else {
            panic!("{first:?}")
        };
        assert_eq!(cam.serial, "843112070001");
        assert_eq!(cam.depth_nodes, vec!["/dev/video0".to_string()]);
        assert!(cam.is_usb3());
        assert!(w.check().is_empty());
        // A second camera on USB 2, then the first one leaves.
        plug(&t, "2-2", "843112070002", "480", None);
        let c = w.changes();
        assert!(matches!(&c[..], [BusChange::Arrived(c)] if !c.is_usb3() && c.port_path == "2-2"));
        std::fs::remove_dir_all(t.join("bus/usb/devices/2-1")).unwrap();
        assert_eq!(
            w.check(),
            vec![BusChange::Left {
                port_path: "2-1".into()
            }]
        );
        // It comes back on the same port.
        plug(&t, "2-1", "843112070001", "5000", Some("video4"));
        let back = w.check();
        assert!(matches!(&back[..], [BusChange::Arrived(c)] if c.port_path == "2-1"));
        assert_eq!(w.cameras().len(), 2);
        // Another camera on that port: the old one left, a new one arrived.
        std::fs::write(t.join("bus/usb/devices/2-1/serial"), "999\n").unwrap();
        let swapped = w.check();
        assert_eq!(swapped.len(), 2, "{swapped:?}");
        let _ = std::fs::remove_dir_all(&t);
    }

    #[test]
    fn libusb_lists_devices_or_says_why_not() {
        // No D415 is attached to a development machine or CI: the list is empty, or libusb
        // names why it cannot look (a container without /dev/bus/usb).
        match enumerate_rusb(Path::new("/sys")) {
            Ok(cams) => assert!(cams.iter().all(|c| !c.port_path.is_empty())),
            Err(e) => assert!(e.starts_with("libusb cannot"), "{e}"),
        }
        let e = BulkTransport::open("9-9.9.9").unwrap_err();
        assert!(
            e.contains("no USB device at port 9-9.9.9") || e.starts_with("libusb"),
            "{e}"
        );
    }
}
