//! Wire types of a pose frame, encoded with postcard into a caller-owned buffer.
//! The Ethernet issue refines this into protocol v1 (header, latency stamps, camera health);
//! this is the frame the pipeline produces today.

use core::fmt;

use heapless::Vec as HVec;
use serde::{Deserialize, Serialize};

use crate::body::{JOINT_COUNT, MARKER_COUNT};

/// One pose frame must fit one UDP datagram of this size.
pub const MAX_DATAGRAM_BYTES: usize = 1400;

/// A labelled marker.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MarkerSample {
    /// Index into [`crate::body::MARKER_LABELS`].
    pub label: u8,
    /// World frame, millimetres.
    pub position_mm: [f32; 3],
    /// 0 = none, 255 = certain.
    pub confidence: u8,
    /// Bit c set when camera c saw the raw point this marker came from.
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

/// The solved pose of one frame set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseFrame {
    pub sequence: u32,
    /// Trigger time of the frame set, monotonic nanoseconds.
    pub trigger_time_nanos: u64,
    /// Bit flags (reserved for protocol v1).
    pub flags: u16,
    pub markers: HVec<MarkerSample, MARKER_COUNT>,
    pub joints: HVec<JointSample, JOINT_COUNT>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WireError {
    /// The output buffer is too small for the encoded frame.
    BufferTooSmall,
    /// The bytes are not a valid pose frame (truncated, garbage, or trailing bytes).
    Malformed,
}

impl fmt::Display for WireError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BufferTooSmall => write!(f, "pose frame does not fit the output buffer"),
            Self::Malformed => write!(f, "bytes are not a valid pose frame"),
        }
    }
}

/// Encodes `frame` into `buf`, returning the used prefix.
pub fn encode<'b>(frame: &PoseFrame, buf: &'b mut [u8]) -> Result<&'b mut [u8], WireError> {
    postcard::to_slice(frame, buf).map_err(|_| WireError::BufferTooSmall)
}

/// Decodes one frame; trailing bytes are an error.
pub fn decode(bytes: &[u8]) -> Result<PoseFrame, WireError> {
    match postcard::take_from_bytes::<PoseFrame>(bytes) {
        Ok((frame, [])) => Ok(frame),
        _ => Err(WireError::Malformed),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn full_frame() -> PoseFrame {
        let mut f = PoseFrame {
            sequence: u32::MAX,
            trigger_time_nanos: u64::MAX,
            flags: 0xffff,
            markers: HVec::new(),
            joints: HVec::new(),
        };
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
                orientation_xyzw_i16: [i16::MIN, i16::MAX, -1, 32767],
                confidence: 200,
            };
            assert!(f.joints.push(j).is_ok());
        }
        f
    }

    #[test]
    fn worst_case_frame_fits_one_datagram_and_round_trips() {
        let f = full_frame();
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let n = encode(&f, &mut buf).unwrap().len();
        assert!(n <= MAX_DATAGRAM_BYTES, "{n} bytes");
        assert_eq!(decode(&buf[..n]).unwrap(), f);
    }

    #[test]
    fn truncated_small_and_trailing_are_errors() {
        let f = full_frame();
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let n = encode(&f, &mut buf).unwrap().len();
        assert_eq!(decode(&buf[..n - 1]), Err(WireError::Malformed));
        assert_eq!(decode(&buf[..n + 1]), Err(WireError::Malformed));
        let mut small = [0u8; 64];
        assert_eq!(encode(&f, &mut small), Err(WireError::BufferTooSmall));
        assert_eq!(decode(&[0xff; 40]), Err(WireError::Malformed));
    }
}
