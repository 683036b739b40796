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
