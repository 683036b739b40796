//! One D415 from the bus to streaming: its nodes (sysfs, V4L2 formats), the hardware
//! monitor (bulk interface 5 through rusb, else the UVC extension unit), identity, factory
//! calibration and slave sync through the device state machine, the marker controls, then
//! the four V4L2 streams paired by [`D415Camera`]. Each step's failure names the camera and
//! what to do; the caller keeps running the other cameras.
//!
//! Not exercised against a real camera yet (none was available): the steps are each tested
//! on their own (fixtures, fakes, the kernel's vivid and GPIO drivers), this sequence is not.

use std::path::PathBuf;
use std::time::Duration;

use democap_core::d415::{DeviceInfo, Table25};
use democap_core::frame::{FrameSize, Intrinsics};

use crate::d415::{Device, DeviceState, Hwm, HwmTransport, TransportError, XuTransport};
use crate::usb::{BulkTransport, UsbCamera};
use crate::v4l2::{D415Camera, D415Nodes, V4l2Stream, classify, controls, probe_node};

/// The streaming mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Mode {
    pub width: u16,
    pub height: u16,
    pub fps: u32,
}

impl Mode {
    /// The modes the D415 offers for depth and IR that the box supports.
    pub fn validate(&self) -> Result<(), String> {
        let ok = match (self.width, self.height) {
            (848, 480) => matches!(self.fps, 6 | 15 | 30 | 60 | 90),
            (1280, 720) => matches!(self.fps, 6 | 15 | 30),
            (640, 480) | (640, 360) | (480, 270) | (424, 240) => {
                matches!(self.fps, 6 | 15 | 30 | 60 | 90)
            }
            _ => false,
        };
        if ok {
            Ok(())
        } else {
            Err(format!(
                "{}x{} at {} fps is not a D415 depth mode (848x480 at 6/15/30/60/90, \
                 1280x720 at 6/15/30, ...)",
                self.width, self.height, self.fps
            ))
        }
    }
}

/// Driver buffers per stream: the pipeline may hold three lent frames (its hand-off) and
/// the camera thread one, which leaves the driver two to fill.
pub const STREAM_BUFFERS: u32 = 6;

/// Whichever hardware-monitor transport could be opened.
#[derive(Debug)]
pub enum AnyTransport {
    Bulk(BulkTransport),
    Xu(XuTransport),
}

impl AnyTransport {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Bulk(_) => "USB bulk, interface 5",
            Self::Xu(_) => "UVC extension unit",
        }
    }
}

impl HwmTransport for AnyTransport {
    fn exchange(&mut self, request: &[u8], reply: &mut [u8]) -> Result<usize, TransportError> {
        match self {
            Self::Bulk(t) => t.exchange(request, reply),
            Self::Xu(t) => t.exchange(request, reply),
        }
    }
}

/// Opens the hardware monitor of `usb`: bulk first, the extension unit on `depth_node`
/// when bulk cannot be had (no permission on usbfs, interface claimed).
pub fn open_hwm(
    usb: &UsbCamera,
    depth_node: &std::path::Path,
) -> Result<Hwm<AnyTransport>, String> {
    match BulkTransport::open(&usb.port_path) {
        Ok(t) => Ok(Hwm::new(AnyTransport::Bulk(t))),
        Err(bulk) => XuTransport::open(depth_node)
            .map(|t| Hwm::new(AnyTransport::Xu(t)))
            .map_err(|xu| {
                format!("no hardware-monitor transport: bulk: {bulk}; extension unit: {xu}")
            }),
    }
}

/// The nodes of `usb`'s depth function.
pub fn find_nodes(usb: &UsbCamera) -> Result<D415Nodes, String> {
    if usb.depth_nodes.is_empty() {
        return Err(format!(
            "camera at {}: no video nodes (is uvcvideo loaded and bound to interface 0?)",
            usb.port_path
        ));
    }
    let mut infos = Vec::new();
    for n in &usb.depth_nodes {
        infos.push(probe_node(&PathBuf::from(n)).map_err(|e| e.to_string())?);
    }
    classify(&infos).map_err(|e| format!("camera at {}: {e}", usb.port_path))
}

/// A camera streaming, and what was read from it.
#[derive(Debug)]
pub struct Streaming {
    pub camera: D415Camera<V4l2Stream>,
    pub info: DeviceInfo,
    pub table: Table25,
    pub nodes: D415Nodes,
    pub transport: &'static str,
}

/// The factory intrinsics of `mode` from table 25.
pub fn intrinsics(table: &Table25, mode: Mode) -> Result<Intrinsics, String> {
    let m = table
        .intrinsics(mode.width, mode.height)
        .ok_or_else(|| format!("no factory intrinsics for {}x{}", mode.width, mode.height))?;
    let size = FrameSize::new(mode.width, mode.height).map_err(|e| format!("{e:?}"))?;
    let i = Intrinsics {
        size,
        fx: m.fx,
        fy: m.fy,
        ppx: m.ppx,
        ppy: m.ppy,
    };
    i.validate().map_err(|e| {
        format!(
            "factory intrinsics for {}x{} are unusable: {e:?}",
            mode.width, mode.height
        )
    })?;
    Ok(i)
}

/// Brings camera `id` up through `device`'s state machine: configured (identity,
/// calibration, slave sync), controls set, streaming. On failure the device is left
/// `Failed` or `Lost` with the reason, which is also returned.
pub fn bring_up(
    id: u8,
    usb: &UsbCamera,
    device: &mut Device,
    mode: Mode,
    settings: &controls::MarkerSettings,
) -> Result<Streaming, String> {
    mode.validate()?;
    if !usb.is_usb3() {
        let why = format!(
            "on USB 2 ({} Mbit/s): the D415 offers only low-bandwidth modes there; plug it \
             into a USB 3 port",
            usb.speed_mbps
        );
        device.lost(&why);
        return Err(why);
    }
    let nodes = find_nodes(usb)?;
    let mut hwm = open_hwm(usb, &nodes.depth)?;
    let transport = hwm.transport().name();
    device.configure(&mut hwm, mode.width, mode.height);
    let (info, table) = match &device.state {
        DeviceState::Configured { info, table } => (*info, **table),
        DeviceState::Failed { reason } | DeviceState::Lost { reason } => {
            return Err(format!("camera at {}: {reason}", usb.port_path));
        }
        other => {
            return Err(format!(
                "camera at {}: not configured ({other:?})",
                usb.port_path
            ));
        }
    };
    let intrinsics = intrinsics(&table, mode)?;
    let control_node = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&nodes.depth)
        .map_err(|e| format!("{}: open for controls: {e}", nodes.depth.display()))?;
    {
        use std::os::fd::AsRawFd;
        controls::apply(control_node.as_raw_fd(), settings)
            .map_err(|e| format!("{}: {e}", nodes.depth.display()))?;
    }
    let (w, h) = (u32::from(mode.width), u32::from(mode.height));
    let open = |video: &std::path::Path, fourcc: [u8; 4], meta: &Option<PathBuf>| {
        let v = V4l2Stream::video(video, fourcc, w, h, mode.fps, STREAM_BUFFERS)
            .map_err(|e| e.to_string())?;
        let m = match meta {
            Some(m) => {
                Some(V4l2Stream::meta(m, *b"D4XX", STREAM_BUFFERS).map_err(|e| e.to_string())?)
            }
            None => None,
        };
        Ok::<_, String>((v, m))
    };
    let depth = open(&nodes.depth, *b"Z16 ", &nodes.depth_meta)?;
    let ir = open(&nodes.ir, *b"GREY", &nodes.ir_meta)?;
    device.start_streaming();
    // Two frame periods: a frame later than that is reported as a timeout, and tried again.
    let timeout = Duration::from_secs_f64(2.0 / f64::from(mode.fps.max(1)));
    Ok(Streaming {
        camera: D415Camera::new(id, intrinsics, 1.0, depth, ir, timeout),
        info,
        table,
        nodes,
        transport,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn modes_are_checked_and_usb2_is_refused_by_name() {
        assert!(
            Mode {
                width: 848,
                height: 480,
                fps: 90
            }
            .validate()
            .is_ok()
        );
        let e = Mode {
            width: 1280,
            height: 720,
            fps: 90,
        }
        .validate()
        .unwrap_err();
        assert!(
            e.contains("1280x720 at 90 fps is not a D415 depth mode"),
            "{e}"
        );
        let usb = UsbCamera {
            port_path: "2-1".into(),
            serial: "1".into(),
            speed_mbps: 480,
            depth_nodes: vec![],
        };
        let mut d = Device::arrived("2-1");
        let e = bring_up(
            0,
            &usb,
            &mut d,
            Mode {
                width: 848,
                height: 480,
                fps: 90,
            },
            &controls::MarkerSettings {
                exposure_micros: 500,
                laser_power_mw: 150,
                gain: 16,
            },
        )
        .unwrap_err();
        assert!(
            e.contains("USB 2 (480 Mbit/s)") && e.contains("USB 3 port"),
            "{e}"
        );
        assert!(matches!(d.state, DeviceState::Lost { .. }));
        let usb3 = UsbCamera {
            speed_mbps: 5000,
            ..usb
        };
        let e = find_nodes(&usb3).unwrap_err();
        assert!(e.contains("no video nodes"), "{e}");
    }
}
