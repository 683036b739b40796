//! Byte formats of the Intel RealSense D415 that the box speaks without librealsense
//! (`shared/docs/d415.md`): hardware-monitor (HWM) command packets and replies, the GVD
//! device-info reply, calibration table 25 (with its CRC), and the D4XX per-frame metadata.
//! Pure functions over caller buffers; the transports (rusb bulk, UVC extension unit) live
//! in `board/`.

use core::fmt;

/// USB vendor and product of the D415.
pub const VENDOR_ID: u16 = 0x8086;
pub const PRODUCT_ID: u16 = 0x0ad3;

/// Largest HWM packet.
pub const HWM_MAX_BYTES: usize = 1024;
const HWM_MAGIC: u16 = 0xCDAB;

/// HWM opcodes used by the box.
pub mod opcode {
    pub const GVD: u32 = 0x10;
    pub const GETINTCAL: u32 = 0x15;
    pub const HWRST: u32 = 0x20;
    pub const GTEMP: u32 = 0x2A;
    pub const SET_CAM_SYNC: u32 = 0x69;
    pub const GET_CAM_SYNC: u32 = 0x6A;
    pub const RECPARAMSGET: u32 = 0x7E;
    pub const MRD: u32 = 0x01;
}

/// Inter-camera sync modes of a rolling-shutter D415 (SET_CAM_SYNC param1).
pub mod sync_mode {
    pub const DEFAULT: u32 = 0;
    pub const MASTER: u32 = 1;
    pub const SLAVE: u32 = 2;
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum D415Error {
    /// The output buffer cannot hold the packet, or the data exceeds 1024 bytes.
    TooLong,
    /// Fewer bytes than the format needs.
    Short { needed: usize, got: usize },
    /// The reply echoes another opcode.
    OpcodeMismatch { expected: u32, got: u32 },
    /// The camera answered with an error code (see [`hwm_error_name`]).
    Device { code: i32 },
    /// Table 25's CRC does not match its contents.
    Crc { stored: u32, computed: u32 },
    /// Table 25's header announces a size the reply does not have.
    TableSize { announced: u32, got: usize },
    /// The metadata does not walk: a block runs past the buffer.
    BadBlock { offset: usize },
}

/// The camera's name for an HWM error code (librealsense's `hwmon_response`).
pub fn hwm_error_name(code: i32) -> &'static str {
    const NAMES: [&str; 65] = [
        "success",
        "invalid command",
        "start NG end address",
        "address space not aligned",
        "address space too small",
        "read-only",
        "invalid parameter",
        "HW not ready",
        "I2C access failed",
        "no expected user action",
        "integrity error",
        "null or zero size string",
        "GPIO pin number invalid",
        "GPIO pin direction invalid",
        "illegal address",
        "illegal size",
        "params table not valid",
        "params table id not valid",
        "params table wrong existing size",
        "invalid CRC",
        "not authorised flash write",
        "no data to return",
        "SPI read failed",
        "SPI write failed",
        "SPI erase sector failed",
        "table is empty",
        "I2C seq delay",
        "command is locked",
        "calibration invalid table id",
        "value out of range",
        "invalid depth format",
        "depth flow error",
        "timeout",
        "not safe check failed",
        "flash region is locked",
        "summing event timeout",
        "SDS corrupted",
        "SDS verification failed",
        "illegal HW state",
        "Realtek not loaded",
        "wake up device not supported",
        "resource busy",
        "max error value",
        "PWM not supported",
        "PWM stereo module not connected",
        "UVC stream invalid stream request",
        "UVC control manual exposure invalid",
        "UVC control manual gain invalid",
        "eye-safety payload failure",
        "projector test failed",
        "thread modify failed",
        "hot laser power reduce",
        "hot laser disable",
        "flag B laser disable",
        "no state change",
        "EEPROM is locked",
        "OEM invalid id",
        "Realtek not updated",
        "function not supported",
        "ISP not implemented",
        "ISP not supported",
        "ISP not permitted",
        "ISP not present",
        "ISP fail",
        "unresolved error",
    ];
    if code > 0 {
        return "not an error code";
    }
    NAMES
        .get(code.unsigned_abs() as usize)
        .copied()
        .unwrap_or("unknown error code")
}

impl fmt::Display for D415Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TooLong => write!(f, "HWM packet longer than {HWM_MAX_BYTES} bytes"),
            Self::Short { needed, got } => {
                write!(f, "reply has {got} bytes, the format needs {needed}")
            }
            Self::OpcodeMismatch { expected, got } => {
                write!(f, "reply to opcode {expected:#x} echoes {got:#x}")
            }
            Self::Device { code } => {
                write!(f, "camera error {code} ({})", hwm_error_name(*code))
            }
            Self::Crc { stored, computed } => write!(
                f,
                "calibration table CRC is {stored:#010x}, its contents give {computed:#010x}: corrupt"
            ),
            Self::TableSize { announced, got } => write!(
                f,
                "calibration table announces {announced} bytes, the reply holds {got}"
            ),
            Self::BadBlock { offset } => write!(f, "metadata block at byte {offset} is malformed"),
        }
    }
}

fn u16_le(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_le(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn f32_le(b: &[u8], at: usize) -> f32 {
    f32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn need(b: &[u8], needed: usize) -> Result<(), D415Error> {
    if b.len() < needed {
        Err(D415Error::Short {
            needed,
            got: b.len(),
        })
    } else {
        Ok(())
    }
}

/// Encodes an HWM command: u16 length (total - 4), magic, opcode, four params, data.
pub fn encode_command<'b>(
    op: u32,
    params: [u32; 4],
    data: &[u8],
    buf: &'b mut [u8],
) -> Result<&'b [u8], D415Error> {
    let total = 24 + data.len();
    if total > HWM_MAX_BYTES || buf.len() < total {
        return Err(D415Error::TooLong);
    }
    buf[0..2].copy_from_slice(&((total - 4) as u16).to_le_bytes());
    buf[2..4].copy_from_slice(&HWM_MAGIC.to_le_bytes());
    buf[4..8].copy_from_slice(&op.to_le_bytes());
    for (i, p) in params.iter().enumerate() {
        buf[8 + 4 * i..12 + 4 * i].copy_from_slice(&p.to_le_bytes());
    }
    buf[24..total].copy_from_slice(data);
    Ok(&buf[..total])
}

/// The payload of an HWM reply to `op`, or the camera's error.
pub fn parse_reply(reply: &[u8], op: u32) -> Result<&[u8], D415Error> {
    need(reply, 4)?;
    let echo = u32_le(reply, 0);
    let code = echo as i32;
    if code < 0 {
        return Err(D415Error::Device { code });
    }
    if echo != op {
        return Err(D415Error::OpcodeMismatch {
            expected: op,
            got: echo,
        });
    }
    Ok(&reply[4..])
}

/// Where the UVC extension-unit transport's 1024-byte reply buffer holds the reply length.
pub const XU_REPLY_LENGTH_OFFSET: usize = 1020;

/// The reply inside the extension unit's GET_CUR buffer: its first `length + 4` bytes, where
/// `length` is the u32 at [`XU_REPLY_LENGTH_OFFSET`] (librealsense's rule). A length that
/// runs into the length field itself is refused as garbled.
pub fn xu_reply(buf: &[u8]) -> Result<&[u8], D415Error> {
    need(buf, HWM_MAX_BYTES)?;
    let length = u32_le(buf, XU_REPLY_LENGTH_OFFSET) as usize;
    let total = length.saturating_add(4);
    if total > XU_REPLY_LENGTH_OFFSET {
        return Err(D415Error::TableSize {
            announced: length as u32,
            got: XU_REPLY_LENGTH_OFFSET - 4,
        });
    }
    Ok(&buf[..total])
}

/// The GVD (device info) fields the box uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DeviceInfo {
    /// Firmware version, most significant first (e.g. 5.16.0.1).
    pub firmware: [u8; 4],
    /// The optical module serial printed on the camera (6 bytes, shown as 12 hex digits).
    pub optical_serial: [u8; 6],
    /// 1 rolling, 2 global.
    pub shutter_type: u8,
}

/// Parses a GVD reply payload.
pub fn parse_gvd(payload: &[u8]) -> Result<DeviceInfo, D415Error> {
    need(payload, 167)?;
    let mut optical_serial = [0u8; 6];
    optical_serial.copy_from_slice(&payload[48..54]);
    Ok(DeviceInfo {
        firmware: [payload[15], payload[14], payload[13], payload[12]],
        optical_serial,
        shutter_type: payload[166],
    })
}

/// CRC-32 (IEEE 802.3, reflected, as zlib and crc32fast compute it).
pub fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for b in data {
        crc ^= *b as u32;
        for _ in 0..8 {
            let mask = (crc & 1).wrapping_neg();
            crc = (crc >> 1) ^ (0xEDB8_8320 & mask);
        }
    }
    !crc
}

/// Rectified pinhole intrinsics of one resolution, pixels.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ModeIntrinsics {
    pub fx: f32,
    pub fy: f32,
    pub ppx: f32,
    pub ppy: f32,
}

/// Resolutions of table 25's intrinsics entries, by index (0 where the index is unused).
pub const TABLE25_RESOLUTIONS: [(u16, u16); 16] = [
    (1920, 1080),
    (1280, 720),
    (640, 480),
    (848, 480),
    (640, 360),
    (424, 240),
    (320, 240),
    (480, 270),
    (1280, 800),
    (960, 540),
    (0, 0),
    (0, 0),
    (640, 400),
    (576, 576),
    (720, 720),
    (1152, 1152),
];

/// Calibration table 25 (depth/IR coefficients), checked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Table25 {
    pub version: u16,
    pub table_type: u16,
    /// |baseline| between the IR imagers, mm.
    pub baseline_mm: f32,
    pub modes: [ModeIntrinsics; 16],
}

impl Table25 {
    /// Intrinsics of a resolution, if the table has them.
    pub fn intrinsics(&self, width: u16, height: u16) -> Option<ModeIntrinsics> {
        TABLE25_RESOLUTIONS
            .iter()
            .position(|r| *r == (width, height) && width > 0)
            .map(|i| self.modes[i])
            .filter(|m| m.fx > 0.0 && m.fy > 0.0)
    }
}

/// Bytes of table 25 (payload after the opcode echo).
pub const TABLE25_BYTES: usize = 576;

/// Parses and CRC-checks table 25.
pub fn parse_table25(payload: &[u8]) -> Result<Table25, D415Error> {
    need(payload, TABLE25_BYTES)?;
    let size = u32_le(payload, 4);
    if (size as usize) + 16 > payload.len() || size < (TABLE25_BYTES - 16) as u32 {
        return Err(D415Error::TableSize {
            announced: size,
            got: payload.len().saturating_sub(16),
        });
    }
    let stored = u32_le(payload, 12);
    let computed = crc32(&payload[16..16 + size as usize]);
    if stored != computed {
        return Err(D415Error::Crc { stored, computed });
    }
    let mut modes = [ModeIntrinsics::default(); 16];
    for (i, m) in modes.iter_mut().enumerate() {
        let at = 256 + 16 * i;
        *m = ModeIntrinsics {
            fx: f32_le(payload, at),
            fy: f32_le(payload, at + 4),
            ppx: f32_le(payload, at + 8),
            ppy: f32_le(payload, at + 12),
        };
    }
    Ok(Table25 {
        version: u16::from_be_bytes([payload[0], payload[1]]),
        table_type: u16_le(payload, 2),
        baseline_mm: f32_le(payload, 160).abs(),
        modes,
    })
}

/// The D4XX metadata of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameMetadata {
    /// When uvcvideo took the buffer, CLOCK_MONOTONIC ns.
    pub host_nanos: u64,
    /// UVC presentation timestamp, device microseconds.
    pub pts_micros: u32,
    pub frame_counter: Option<u32>,
    pub sensor_timestamp_micros: Option<u32>,
    pub exposure_micros: Option<u32>,
    pub frame_interval_micros: Option<u32>,
    pub pipe_latency_micros: Option<u32>,
}

impl FrameMetadata {
    /// Mid-exposure time on the device clock (PTS minus the sensor timestamp field, as the
    /// D4XX layout defines it), when the capture-timing block was present.
    pub fn mid_exposure_device_micros(&self) -> Option<u32> {
        self.sensor_timestamp_micros
            .map(|s| self.pts_micros.wrapping_sub(s))
    }
}

/// Id of the D4XX capture-timing block.
pub const CAPTURE_TIMING_BLOCK: u32 = 0x8000_0001;

/// Parses a D4XX metadata buffer: 12 bytes of uvcvideo header (u64 ns, u16 SOF, u8 length,
/// u8 flags), the UVC payload header (u8 length, u8 info, u32 PTS, SCR), then blocks of
/// `{u32 id, u32 size including this header, ...}`, walked by size.
pub fn parse_metadata(buf: &[u8]) -> Result<FrameMetadata, D415Error> {
    need(buf, 12 + 6)?;
    let host_nanos = u64::from_le_bytes([
        buf[0], buf[1], buf[2], buf[3], buf[4], buf[5], buf[6], buf[7],
    ]);
    let uvc_len = buf[12] as usize;
    need(buf, 12 + uvc_len.max(6))?;
    let mut m = FrameMetadata {
        host_nanos,
        pts_micros: u32_le(buf, 14),
        ..FrameMetadata::default()
    };
    let mut at = 12 + uvc_len;
    while at + 8 <= buf.len() {
        let id = u32_le(buf, at);
        let size = u32_le(buf, at + 4) as usize;
        if size < 8 || at + size > buf.len() {
            return Err(D415Error::BadBlock { offset: at });
        }
        if id == CAPTURE_TIMING_BLOCK && size >= 40 {
            m.frame_counter = Some(u32_le(buf, at + 16));
            m.sensor_timestamp_micros = Some(u32_le(buf, at + 20));
            m.exposure_micros = Some(u32_le(buf, at + 28));
            m.frame_interval_micros = Some(u32_le(buf, at + 32));
            m.pipe_latency_micros = Some(u32_le(buf, at + 36));
        }
        at += size;
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec::Vec;

    #[test]
    fn the_extension_unit_reply_is_cut_by_its_length_field() {
        let mut buf = [0u8; 1024];
        buf[..4].copy_from_slice(&opcode::GVD.to_le_bytes());
        buf[4..8].copy_from_slice(&[1, 2, 3, 4]);
        buf[1020..].copy_from_slice(&4u32.to_le_bytes());
        let r = xu_reply(&buf).unwrap();
        assert_eq!(r, &buf[..8]);
        assert_eq!(parse_reply(r, opcode::GVD).unwrap(), &[1, 2, 3, 4]);
        // A garbled length, and a short buffer.
        buf[1020..].copy_from_slice(&5000u32.to_le_bytes());
        assert!(matches!(
            xu_reply(&buf),
            Err(D415Error::TableSize {
                announced: 5000,
                ..
            })
        ));
        assert_eq!(
            xu_reply(&buf[..100]),
            Err(D415Error::Short {
                needed: 1024,
                got: 100
            })
        );
    }

    #[test]
    fn getintcal_25_packet_is_byte_exact() {
        let mut buf = [0u8; 64];
        let p = encode_command(opcode::GETINTCAL, [25, 0, 0, 0], &[], &mut buf).unwrap();
        let expect = [
            0x14, 0x00, 0xAB, 0xCD, 0x15, 0, 0, 0, 0x19, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
            0,
        ];
        assert_eq!(p, &expect);
        let big = [0u8; 1001];
        assert_eq!(
            encode_command(opcode::GVD, [0; 4], &big, &mut [0u8; 1100]),
            Err(D415Error::TooLong)
        );
        let sync = encode_command(
            opcode::SET_CAM_SYNC,
            [sync_mode::SLAVE, 0, 0, 0],
            &[],
            &mut buf,
        )
        .unwrap();
        assert_eq!(&sync[4..12], &[0x69, 0, 0, 0, 2, 0, 0, 0]);
    }

    #[test]
    fn replies_and_every_error_code() {
        let mut ok = Vec::from(opcode::GVD.to_le_bytes());
        ok.extend([1, 2, 3]);
        assert_eq!(parse_reply(&ok, opcode::GVD).unwrap(), &[1, 2, 3]);
        assert_eq!(
            parse_reply(&ok, opcode::GETINTCAL),
            Err(D415Error::OpcodeMismatch {
                expected: 0x15,
                got: 0x10
            })
        );
        assert!(matches!(
            parse_reply(&[1, 2], 1),
            Err(D415Error::Short { .. })
        ));
        for code in -64i32..=-1 {
            let reply = code.to_le_bytes();
            let e = parse_reply(&reply, opcode::GVD).unwrap_err();
            assert_eq!(e, D415Error::Device { code });
            let name = hwm_error_name(code);
            assert!(name != "unknown error code" && !name.is_empty(), "{code}");
        }
        assert_eq!(hwm_error_name(-1), "invalid command");
        assert_eq!(hwm_error_name(-21), "no data to return");
        assert_eq!(hwm_error_name(-99), "unknown error code");
    }

    #[test]
    fn gvd_fields() {
        let mut p = [0u8; 200];
        p[12..16].copy_from_slice(&[1, 0, 16, 5]);
        p[48..54].copy_from_slice(&[0x84, 0x24, 0x12, 0x34, 0x56, 0x78]);
        p[166] = 1;
        let g = parse_gvd(&p).unwrap();
        assert_eq!(g.firmware, [5, 16, 0, 1]);
        assert_eq!(g.optical_serial, [0x84, 0x24, 0x12, 0x34, 0x56, 0x78]);
        assert_eq!(g.shutter_type, 1);
        assert!(parse_gvd(&p[..100]).is_err());
    }

    /// A table 25 payload built from the documented layout.
    fn table25(baseline: f32) -> Vec<u8> {
        let mut t = std::vec![0u8; TABLE25_BYTES];
        t[0..2].copy_from_slice(&0x0203u16.to_be_bytes());
        t[2..4].copy_from_slice(&25u16.to_le_bytes());
        t[4..8].copy_from_slice(&((TABLE25_BYTES - 16) as u32).to_le_bytes());
        t[160..164].copy_from_slice(&baseline.to_le_bytes());
        let at = 256 + 16 * 3; // 848x480
        for (k, v) in [612.5f32, 611.75, 423.9, 239.1].iter().enumerate() {
            t[at + 4 * k..at + 4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
        let crc = crc32(&t[16..]);
        t[12..16].copy_from_slice(&crc.to_le_bytes());
        t
    }

    #[test]
    fn table25_parses_and_a_corrupt_crc_is_refused() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        let t = table25(-55.1);
        let p = parse_table25(&t).unwrap();
        assert_eq!(p.version, 0x0203);
        assert_eq!(p.table_type, 25);
        assert!((p.baseline_mm - 55.1).abs() < 1e-4);
        let k = p.intrinsics(848, 480).unwrap();
        assert_eq!((k.fx, k.fy, k.ppx, k.ppy), (612.5, 611.75, 423.9, 239.1));
        assert!(
            p.intrinsics(1280, 720).is_none(),
            "an empty entry is not intrinsics"
        );
        let mut bad = t.clone();
        bad[300] ^= 0x01;
        assert!(matches!(parse_table25(&bad), Err(D415Error::Crc { .. })));
        let mut big = t.clone();
        big[4..8].copy_from_slice(&9999u32.to_le_bytes());
        assert!(matches!(
            parse_table25(&big),
            Err(D415Error::TableSize { .. })
        ));
        assert!(matches!(
            parse_table25(&t[..100]),
            Err(D415Error::Short { .. })
        ));
    }

    #[test]
    fn metadata_walks_blocks_by_size() {
        let mut b = Vec::new();
        b.extend(123_456_789_000u64.to_le_bytes());
        b.extend(7u16.to_le_bytes());
        b.push(12 + 12);
        b.push(0);
        // UVC payload header: length 12, info, PTS, 6-byte SCR.
        b.push(12);
        b.push(0x8d);
        b.extend(50_000_000u32.to_le_bytes());
        b.extend([0u8; 6]);
        // An unknown block first, then capture timing.
        b.extend(0x8000_0004u32.to_le_bytes());
        b.extend(12u32.to_le_bytes());
        b.extend([9u8; 4]);
        let start = b.len();
        b.extend(CAPTURE_TIMING_BLOCK.to_le_bytes());
        b.extend(40u32.to_le_bytes());
        b.extend(1u32.to_le_bytes()); // +8 version
        b.extend(0xffu32.to_le_bytes()); // +12 flags
        b.extend(4242u32.to_le_bytes()); // +16 frame counter
        b.extend(750u32.to_le_bytes()); // +20 sensor timestamp
        b.extend(8000u32.to_le_bytes()); // +24 readout
        b.extend(1500u32.to_le_bytes()); // +28 exposure
        b.extend(33_333u32.to_le_bytes()); // +32 frame interval
        b.extend(12_000u32.to_le_bytes()); // +36 pipe latency
        assert_eq!(b.len() - start, 40);
        let m = parse_metadata(&b).unwrap();
        assert_eq!(m.host_nanos, 123_456_789_000);
        assert_eq!(m.frame_counter, Some(4242));
        assert_eq!(m.exposure_micros, Some(1500));
        assert_eq!(m.frame_interval_micros, Some(33_333));
        assert_eq!(m.mid_exposure_device_micros(), Some(50_000_000 - 750));
        // A block whose size runs past the buffer.
        let mut bad = b.clone();
        bad[start + 4..start + 8].copy_from_slice(&400u32.to_le_bytes());
        assert_eq!(
            parse_metadata(&bad),
            Err(D415Error::BadBlock { offset: start })
        );
        // Only the standard header: no capture timing.
        let plain = parse_metadata(&b[..start - 12]).unwrap();
        assert_eq!(plain.frame_counter, None);
    }
}
