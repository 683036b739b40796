//! Protocol v1: one pose frame per UDP datagram (docs/protocol.md).
//!
//! ```text
//! offset  size  field
//! 0       4     magic "DMCP"
//! 4       1     major version (1)
//! 5       1     minor version (0)
//! 6       2     flags, little-endian (FLAG_*)
//! 8       2     payload length in bytes, little-endian
//! 10      n     payload: PoseFrame, postcard-encoded
//! ```
//!
//! Compatibility: a v1 reader accepts every minor version of major 1. Newer minors only
//! append fields at the end of the payload; a reader decodes the fields it knows and ignores
//! the rest of the payload. Another major version is rejected. Encoding writes into a
//! caller-owned buffer and never allocates.

use core::fmt;

use heapless::Vec as HVec;
use serde::{Deserialize, Serialize};

use crate::body::{JOINT_COUNT, MARKER_COUNT};

/// One pose frame must fit one datagram of this size.
pub const MAX_DATAGRAM_BYTES: usize = 1400;
/// Cameras a frame can report on.
pub const MAX_CAMERAS: usize = 8;
/// The first bytes of every datagram.
pub const MAGIC: [u8; 4] = *b"DMCP";
pub const VERSION_MAJOR: u8 = 1;
pub const VERSION_MINOR: u8 = 0;
/// Bytes before the payload.
pub const HEADER_BYTES: usize = 10;

/// The frame comes from the simulated rig, not from cameras.
pub const FLAG_SIMULATED: u16 = 1 << 0;
/// The markers and joints are the simulator's truth, not a solved pose (a test stream for
/// clients until the model runs on the box).
pub const FLAG_SIMULATED_TRUTH: u16 = 1 << 1;
/// At least one camera was late or missing from the frame set.
pub const FLAG_INCOMPLETE: u16 = 1 << 2;
/// The pose could not be solved for this frame set (markers and joints are empty).
pub const FLAG_NOT_SOLVED: u16 = 1 << 3;
/// The box has no calibration; positions are in an uncalibrated frame.
pub const FLAG_UNCALIBRATED: u16 = 1 << 4;

/// How a camera did in this frame set.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CameraHealth {
    pub camera_id: u8,
    /// 0 ok, 1 late, 2 missing, 3 failed (bad frame), 4 lost (unplugged).
    pub status: u8,
    /// Markers this camera detected (saturating).
    pub observations: u8,
    /// Its mid-exposure time minus the trigger time, ns (signed).
    pub exposure_offset_nanos: i32,
}

/// A labelled marker.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MarkerSample {
    /// Index into [`crate::body::MARKER_LABELS`].
    pub label: u8,
    /// World frame, millimetres.
    pub position_mm: [f32; 3],
    /// 0 = none, 255 = certain.
    pub confidence: u8,
    /// Bit c set when camera c saw this marker; 0 = not seen (position predicted).
    pub camera_mask: u8,
}

/// A skeleton joint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointSample {
    /// Index into [`crate::body::JOINT_NAMES`].
    pub joint: u8,
    /// World frame, millimetres.
    pub position_mm: [f32; 3],
    /// Unit quaternion (x, y, z, w) scaled by 32767.
    pub orientation_xyzw_i16: [i16; 4],
    /// 0 = none, 255 = certain.
    pub confidence: u8,
}

/// Latency stamps of a frame: the trigger on the host's monotonic clock, the rest as
/// offsets after it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Stamps {
    /// Trigger pulse, monotonic ns.
    pub trigger_nanos: u64,
    /// The last camera frame of the set arrived, ns after the trigger.
    pub last_frame_offset_nanos: u32,
    /// The pose was solved, ns after the trigger.
    pub solved_offset_nanos: u32,
    /// The datagram was sent, ns after the trigger.
    pub sent_offset_nanos: u32,
}

/// The payload of a datagram.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseFrame {
    pub sequence: u32,
    pub stamps: Stamps,
    pub cameras: HVec<CameraHealth, MAX_CAMERAS>,
    pub markers: HVec<MarkerSample, MARKER_COUNT>,
    pub joints: HVec<JointSample, JOINT_COUNT>,
}

impl PoseFrame {
    pub fn new(sequence: u32) -> Self {
        Self {
            sequence,
            stamps: Stamps::default(),
            cameras: HVec::new(),
            markers: HVec::new(),
            joints: HVec::new(),
        }
    }
}

/// A decoded datagram.
#[derive(Clone, Debug, PartialEq)]
pub struct Datagram {
    pub minor: u8,
    pub flags: u16,
    pub frame: PoseFrame,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WireError {
    /// The output buffer is too small for the encoded frame.
    BufferTooSmall,
    /// Fewer bytes than the header, or than the header's payload length.
    Truncated,
    /// More bytes than the header's payload length.
    TrailingBytes,
    /// The first four bytes are not "DMCP".
    BadMagic,
    /// A major version this reader does not speak.
    UnsupportedVersion { major: u8 },
    /// The payload is not a pose frame (garbage, or a field out of range).
    Malformed,
}

impl fmt::Display for WireError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BufferTooSmall => write!(f, "pose frame does not fit the output buffer"),
            Self::Truncated => write!(f, "datagram is truncated"),
            Self::TrailingBytes => write!(f, "datagram has bytes after its payload"),
            Self::BadMagic => write!(f, "not a democap datagram (bad magic)"),
            Self::UnsupportedVersion { major } => {
                write!(
                    f,
                    "protocol major version {major} is not supported (this reader: 1)"
                )
            }
            Self::Malformed => write!(f, "payload is not a valid pose frame"),
        }
    }
}

/// Encodes a datagram into `buf`, returning the used prefix.
pub fn encode<'b>(flags: u16, frame: &PoseFrame, buf: &'b mut [u8]) -> Result<&'b [u8], WireError> {
    if buf.len() < HEADER_BYTES {
        return Err(WireError::BufferTooSmall);
    }
    let (head, body) = buf.split_at_mut(HEADER_BYTES);
    let n = postcard::to_slice(frame, body)
        .map_err(|_| WireError::BufferTooSmall)?
        .len();
    let len = u16::try_from(n).map_err(|_| WireError::BufferTooSmall)?;
    head[..4].copy_from_slice(&MAGIC);
    head[4] = VERSION_MAJOR;
    head[5] = VERSION_MINOR;
    head[6..8].copy_from_slice(&flags.to_le_bytes());
    head[8..10].copy_from_slice(&len.to_le_bytes());
    Ok(&buf[..HEADER_BYTES + n])
}

/// Decodes one datagram (any minor version of major 1; unknown trailing payload fields of a
/// newer minor are ignored).
pub fn decode(bytes: &[u8]) -> Result<Datagram, WireError> {
    if bytes.len() < HEADER_BYTES {
        return Err(if bytes.len() >= 4 && bytes[..4] != MAGIC {
            WireError::BadMagic
        } else {
            WireError::Truncated
        });
    }
    if bytes[..4] != MAGIC {
        return Err(WireError::BadMagic);
    }
    if bytes[4] != VERSION_MAJOR {
        return Err(WireError::UnsupportedVersion { major: bytes[4] });
    }
    let minor = bytes[5];
    let flags = u16::from_le_bytes([bytes[6], bytes[7]]);
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let payload = &bytes[HEADER_BYTES..];
    if payload.len() < len {
        return Err(WireError::Truncated);
    }
    if payload.len() > len {
        return Err(WireError::TrailingBytes);
    }
    let (frame, rest) =
        postcard::take_from_bytes::<PoseFrame>(payload).map_err(|_| WireError::Malformed)?;
    // A minor-0 payload must be exactly a frame; newer minors may append fields.
    if minor == VERSION_MINOR && !rest.is_empty() {
        return Err(WireError::Malformed);
    }
    Ok(Datagram {
        minor,
        flags,
        frame,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The largest frame: every camera, marker and joint with worst-case varints.
    pub(crate) fn worst_case() -> PoseFrame {
        let mut f = PoseFrame::new(u32::MAX);
        f.stamps = Stamps {
            trigger_nanos: u64::MAX,
            last_frame_offset_nanos: u32::MAX,
            solved_offset_nanos: u32::MAX,
            sent_offset_nanos: u32::MAX,
        };
        for c in 0..MAX_CAMERAS {
            let h = CameraHealth {
                camera_id: c as u8,
                status: 255,
                observations: 255,
                exposure_offset_nanos: i32::MIN,
            };
            assert!(f.cameras.push(h).is_ok());
        }
        for i in 0..MARKER_COUNT {
            let m = MarkerSample {
                label: i as u8,
                position_mm: [-1999.5, 2499.25, f32::MAX],
                confidence: 255,
                camera_mask: 0xff,
            };
            assert!(f.markers.push(m).is_ok());
        }
        for i in 0..JOINT_COUNT {
            let j = JointSample {
                joint: i as u8,
                position_mm: [1.0, 2.0, 3.0],
                orientation_xyzw_i16: [i16::MIN, i16::MAX, i16::MIN, i16::MAX],
                confidence: 200,
            };
            assert!(f.joints.push(j).is_ok());
        }
        f
    }

    #[test]
    fn worst_case_frame_fits_one_datagram_and_round_trips() {
        let f = worst_case();
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let n = encode(FLAG_SIMULATED, &f, &mut buf).unwrap().len();
        // 1,396 bytes with 8 cameras, 53 markers and 19 joints at their largest varints.
        assert!(n <= MAX_DATAGRAM_BYTES, "{n} bytes");
        assert_eq!(n, 1396);
        let d = decode(&buf[..n]).unwrap();
        assert_eq!(d.frame, f);
        assert_eq!(d.flags, FLAG_SIMULATED);
        assert_eq!(d.minor, 0);
    }

    #[test]
    fn bad_datagrams_are_rejected_with_the_reason() {
        let f = worst_case();
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let n = encode(0, &f, &mut buf).unwrap().len();
        let good = buf;
        assert_eq!(decode(&good[..n - 1]), Err(WireError::Truncated));
        assert_eq!(decode(&good[..5]), Err(WireError::Truncated));
        let mut long = [0u8; MAX_DATAGRAM_BYTES + 1];
        long[..n].copy_from_slice(&good[..n]);
        assert_eq!(decode(&long[..n + 1]), Err(WireError::TrailingBytes));
        let mut magic = good;
        magic[0] = b'X';
        assert_eq!(decode(&magic[..n]), Err(WireError::BadMagic));
        let mut major = good;
        major[4] = 2;
        assert_eq!(
            decode(&major[..n]),
            Err(WireError::UnsupportedVersion { major: 2 })
        );
        let mut small = [0u8; 64];
        assert_eq!(encode(0, &f, &mut small), Err(WireError::BufferTooSmall));
        let garbage = [0xffu8; 40];
        assert_eq!(decode(&garbage), Err(WireError::BadMagic));
        let mut junk = [0xffu8; 40];
        junk[..6].copy_from_slice(b"DMCP\x01\x00");
        junk[8..10].copy_from_slice(&30u16.to_le_bytes());
        assert_eq!(decode(&junk), Err(WireError::Malformed));
    }

    #[test]
    fn a_newer_minor_with_appended_fields_is_read() {
        let f = worst_case();
        let mut buf = [0u8; MAX_DATAGRAM_BYTES + 16];
        let n = encode(0, &f, &mut buf).unwrap().len();
        // Minor 1 appends three bytes of some future field.
        buf[5] = 1;
        buf[n..n + 3].copy_from_slice(&[7, 8, 9]);
        let len = (n - HEADER_BYTES + 3) as u16;
        buf[8..10].copy_from_slice(&len.to_le_bytes());
        let d = decode(&buf[..n + 3]).unwrap();
        assert_eq!(d.minor, 1);
        assert_eq!(d.frame, f);
        // The same bytes claiming minor 0 are malformed.
        buf[5] = 0;
        assert_eq!(decode(&buf[..n + 3]), Err(WireError::Malformed));
    }
}
