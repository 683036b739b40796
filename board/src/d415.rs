//! The D415 over the kernel's interfaces: the hardware-monitor (HWM) client over a small
//! transport trait (the real transports are USB bulk on interface 5 via rusb and the UVC
//! extension unit; [`FakeTransport`] replays recorded replies for tests), and the per-camera
//! device state machine: arrival, configuration, streaming, loss and return.

use std::collections::VecDeque;
use std::fmt;

use democap_core::d415::{
    D415Error, DeviceInfo, HWM_MAX_BYTES, Table25, encode_command, opcode, parse_gvd, parse_reply,
    parse_table25, sync_mode,
};

/// Moves one HWM request to the camera and its reply back.
pub trait HwmTransport {
    /// Sends `request`, writes the reply into `reply`, returns its length.
    fn exchange(&mut self, request: &[u8], reply: &mut [u8]) -> Result<usize, TransportError>;
}

/// A transport failure.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum TransportError {
    /// The device is gone.
    Disconnected,
    /// No reply in time.
    Timeout,
    Other(String),
}

/// An HWM failure: the transport's or the camera's.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum HwmError {
    Transport(TransportError),
    Protocol {
        command: &'static str,
        error: D415Error,
    },
}

impl fmt::Display for HwmError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Transport(TransportError::Disconnected) => write!(f, "camera disconnected"),
            Self::Transport(TransportError::Timeout) => write!(f, "camera did not answer in time"),
            Self::Transport(TransportError::Other(m)) => write!(f, "USB transfer failed: {m}"),
            Self::Protocol { command, error } => write!(f, "{command}: {error}"),
        }
    }
}

impl std::error::Error for HwmError {}

/// The hardware-monitor client of one camera.
#[derive(Debug)]
pub struct Hwm<T: HwmTransport> {
    transport: T,
    request: [u8; HWM_MAX_BYTES],
    reply: [u8; HWM_MAX_BYTES],
}

impl<T: HwmTransport> Hwm<T> {
    pub fn new(transport: T) -> Self {
        Self {
            transport,
            request: [0; HWM_MAX_BYTES],
            reply: [0; HWM_MAX_BYTES],
        }
    }

    pub fn transport(&self) -> &T {
        &self.transport
    }

    fn call(&mut self, name: &'static str, op: u32, params: [u32; 4]) -> Result<&[u8], HwmError> {
        let protocol = |error| HwmError::Protocol {
            command: name,
            error,
        };
        let n = encode_command(op, params, &[], &mut self.request)
            .map_err(protocol)?
            .len();
        let got = self
            .transport
            .exchange(&self.request[..n], &mut self.reply)
            .map_err(HwmError::Transport)?;
        parse_reply(&self.reply[..got.min(HWM_MAX_BYTES)], op).map_err(protocol)
    }

    /// Firmware version, optical serial, shutter type.
    pub fn device_info(&mut self) -> Result<DeviceInfo, HwmError> {
        let payload = self.call("GVD", opcode::GVD, [0; 4])?;
        parse_gvd(payload).map_err(|error| HwmError::Protocol {
            command: "GVD",
            error,
        })
    }

    /// Calibration table 25 (intrinsics per resolution, baseline), CRC-checked.
    pub fn depth_calibration(&mut self) -> Result<Table25, HwmError> {
        let payload = self.call("GETINTCAL 25", opcode::GETINTCAL, [25, 0, 0, 0])?;
        parse_table25(payload).map_err(|error| HwmError::Protocol {
            command: "GETINTCAL 25",
            error,
        })
    }

    /// Puts the camera in inter-camera sync slave mode (before streaming).
    pub fn set_slave(&mut self) -> Result<(), HwmError> {
        self.call(
            "SET_CAM_SYNC",
            opcode::SET_CAM_SYNC,
            [sync_mode::SLAVE, 0, 0, 0],
        )?;
        Ok(())
    }

    /// The inter-camera sync mode the camera is in (0 default, 1 master, 2 slave).
    pub fn sync_mode(&mut self) -> Result<u32, HwmError> {
        let payload = self.call("GET_CAM_SYNC", opcode::GET_CAM_SYNC, [0; 4])?;
        match payload {
            [a, b, c, d, ..] => Ok(u32::from_le_bytes([*a, *b, *c, *d])),
            [a, ..] => Ok(u32::from(*a)),
            [] => Err(HwmError::Protocol {
                command: "GET_CAM_SYNC",
                error: D415Error::Short { needed: 1, got: 0 },
            }),
        }
    }

    /// A temperature in degrees Celsius (GTEMP, `sensor` as param1: 0 the laser driver,
    /// 1 the ASIC in librealsense's numbering; not yet checked against a camera).
    pub fn temperature_c(&mut self, sensor: u32) -> Result<i8, HwmError> {
        let payload = self.call("GTEMP", opcode::GTEMP, [sensor, 0, 0, 0])?;
        payload.first().map(|t| *t as i8).ok_or(HwmError::Protocol {
            command: "GTEMP",
            error: D415Error::Short { needed: 1, got: 0 },
        })
    }
}

/// HWM over the depth function's UVC extension unit (unit 3, selector 1) on its video node:
/// works while uvcvideo owns the device and needs no USB permissions beyond the node's.
#[derive(Debug)]
pub struct XuTransport {
    node: std::path::PathBuf,
    file: std::fs::File,
    buf: Box<[u8; HWM_MAX_BYTES]>,
}

/// The extension unit and selector of the HWM transport.
pub const HWM_XU_UNIT: u8 = 3;
pub const HWM_XU_SELECTOR: u8 = 1;

impl XuTransport {
    pub fn open(node: &std::path::Path) -> Result<Self, String> {
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(node)
            .map_err(|e| format!("{}: open: {e}", node.display()))?;
        Ok(Self {
            node: node.to_path_buf(),
            file,
            buf: Box::new([0; HWM_MAX_BYTES]),
        })
    }
}

fn xu_error(node: &std::path::Path, what: &str, e: &std::io::Error) -> TransportError {
    if crate::kernel::is_unplugged(e) {
        return TransportError::Disconnected;
    }
    match e.raw_os_error() {
        Some(libc::ETIMEDOUT) => TransportError::Timeout,
        Some(libc::ENOTTY | libc::EINVAL | libc::ENOENT) => TransportError::Other(format!(
            "{}: {what}: {e} (not a D415 depth node: no HWM extension unit)",
            node.display()
        )),
        _ => TransportError::Other(format!("{}: {what}: {e}", node.display())),
    }
}

impl HwmTransport for XuTransport {
    fn exchange(&mut self, request: &[u8], reply: &mut [u8]) -> Result<usize, TransportError> {
        use std::os::fd::AsRawFd;
        let fd = self.file.as_raw_fd();
        let n = request.len().min(HWM_MAX_BYTES);
        self.buf.fill(0);
        self.buf[..n].copy_from_slice(&request[..n]);
        crate::kernel::xu_query(
            fd,
            HWM_XU_UNIT,
            HWM_XU_SELECTOR,
            crate::kernel::uvc_query::SET_CUR,
            &mut self.buf[..],
        )
        .map_err(|e| xu_error(&self.node, "HWM request (XU SET_CUR)", &e))?;
        self.buf.fill(0);
        crate::kernel::xu_query(
            fd,
            HWM_XU_UNIT,
            HWM_XU_SELECTOR,
            crate::kernel::uvc_query::GET_CUR,
            &mut self.buf[..],
        )
        .map_err(|e| xu_error(&self.node, "HWM reply (XU GET_CUR)", &e))?;
        let got = democap_core::d415::xu_reply(&self.buf[..]).map_err(|e| {
            TransportError::Other(format!("{}: garbled HWM reply: {e:?}", self.node.display()))
        })?;
        let m = got.len().min(reply.len());
        reply[..m].copy_from_slice(&got[..m]);
        Ok(m)
    }
}

/// Replays recorded replies in order and records the requests (tests, and replaying a
/// session captured on a real box).
#[derive(Clone, Debug, Default)]
pub struct FakeTransport {
    pub replies: VecDeque<Result<Vec<u8>, TransportError>>,
    pub requests: Vec<Vec<u8>>,
}

impl HwmTransport for FakeTransport {
    fn exchange(&mut self, request: &[u8], reply: &mut [u8]) -> Result<usize, TransportError> {
        self.requests.push(request.to_vec());
        let r = self
            .replies
            .pop_front()
            .unwrap_or(Err(TransportError::Timeout))?;
        let n = r.len().min(reply.len());
        reply[..n].copy_from_slice(&r[..n]);
        Ok(n)
    }
}

/// The oldest firmware with inter-camera sync slave mode (d415.md).
pub const MIN_SLAVE_FIRMWARE: [u8; 4] = [5, 9, 15, 1];

fn dotted(f: [u8; 4]) -> String {
    format!("{}.{}.{}.{}", f[0], f[1], f[2], f[3])
}

/// Where a camera is in its life.
#[derive(Clone, Debug, PartialEq)]
pub enum DeviceState {
    /// Seen on the bus, not yet configured.
    Arrived,
    /// Identity and calibration read, sync mode set.
    Configured {
        info: DeviceInfo,
        table: Box<Table25>,
    },
    Streaming {
        info: DeviceInfo,
        table: Box<Table25>,
    },
    /// Gone (unplugged, or its node vanished); the rest of the box goes on.
    Lost { reason: String },
    /// Configuration failed; retried on the next arrival.
    Failed { reason: String },
}

/// One camera, by its stable USB port path.
#[derive(Clone, Debug)]
pub struct Device {
    pub port_path: String,
    pub state: DeviceState,
    /// State changes, one line each, for the log and the status.
    pub log: Vec<String>,
}

impl Device {
    pub fn arrived(port_path: &str) -> Self {
        Self {
            port_path: port_path.to_string(),
            state: DeviceState::Arrived,
            log: vec![format!("camera at {port_path}: arrived")],
        }
    }

    fn set(&mut self, state: DeviceState, line: String) {
        self.log
            .push(format!("camera at {}: {line}", self.port_path));
        self.state = state;
    }

    /// Reads identity and calibration and sets slave mode. On failure the camera is marked
    /// failed with the reason (and the others keep running).
    pub fn configure<T: HwmTransport>(&mut self, hwm: &mut Hwm<T>, width: u16, height: u16) {
        let result = (|| {
            let info = hwm.device_info()?;
            if info.firmware < MIN_SLAVE_FIRMWARE {
                return Ok(Err(format!(
                    "firmware {} is older than {}, the first with inter-camera sync slave mode: \
                     update it with Intel's firmware tool",
                    dotted(info.firmware),
                    dotted(MIN_SLAVE_FIRMWARE)
                )));
            }
            let table = hwm.depth_calibration()?;
            hwm.set_slave()?;
            let mode = hwm.sync_mode()?;
            if mode != sync_mode::SLAVE {
                return Ok(Err(format!(
                    "the camera did not take slave sync mode (it reports mode {mode})"
                )));
            }
            Ok::<_, HwmError>(Ok((info, table)))
        })();
        let result = match result {
            Ok(Err(reason)) => {
                self.set(
                    DeviceState::Failed {
                        reason: reason.clone(),
                    },
                    format!("failed: {reason}"),
                );
                return;
            }
            Ok(Ok(v)) => Ok(v),
            Err(e) => Err(e),
        };
        match result {
            Ok((info, table)) if table.intrinsics(width, height).is_some() => {
                let f = info.firmware;
                let line = format!(
                    "configured (firmware {}.{}.{}.{}, slave sync, baseline {:.1} mm)",
                    f[0], f[1], f[2], f[3], table.baseline_mm
                );
                self.set(
                    DeviceState::Configured {
                        info,
                        table: Box::new(table),
                    },
                    line,
                );
            }
            Ok(_) => self.set(
                DeviceState::Failed {
                    reason: format!("no factory intrinsics for {width}x{height}"),
                },
                format!("failed: no factory intrinsics for {width}x{height}"),
            ),
            Err(HwmError::Transport(TransportError::Disconnected)) => {
                self.lost("disconnected during configuration")
            }
            Err(e) => self.set(
                DeviceState::Failed {
                    reason: e.to_string(),
                },
                format!("failed: {e}"),
            ),
        }
    }

    pub fn start_streaming(&mut self) {
        if let DeviceState::Configured { info, table } = &self.state {
            let state = DeviceState::Streaming {
                info: *info,
                table: table.clone(),
            };
            self.set(state, "streaming".into());
        }
    }

    pub fn lost(&mut self, reason: &str) {
        self.set(
            DeviceState::Lost {
                reason: reason.to_string(),
            },
            format!("lost: {reason}"),
        );
    }

    /// The camera came back on the same port: configure again from scratch.
    pub fn returned(&mut self) {
        self.set(DeviceState::Arrived, "returned".into());
    }

    pub fn is_streaming(&self) -> bool {
        matches!(self.state, DeviceState::Streaming { .. })
    }
}
