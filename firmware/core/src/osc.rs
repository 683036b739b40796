//! OSC output: one bundle per frame, time-tagged, with one message per joint
//! `/democap/joint/<JointName>` carrying seven floats: position x, y, z (mm, world frame)
//! and orientation x, y, z, w. Encoded into a caller-owned buffer, no allocation
//! (docs/protocol.md, "OSC").

use crate::body::JOINT_NAMES;
use crate::wire::PoseFrame;

/// A bundle of the 19 joint messages takes 1,328 bytes; this leaves room to spare.
pub const MAX_OSC_BYTES: usize = 2048;
/// Address prefix of the joint messages.
pub const JOINT_ADDRESS_PREFIX: &str = "/democap/joint/";

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OscError {
    BufferTooSmall,
}

struct Writer<'b> {
    buf: &'b mut [u8],
    len: usize,
}

impl Writer<'_> {
    fn bytes(&mut self, b: &[u8]) -> Result<(), OscError> {
        let end = self.len + b.len();
        if end > self.buf.len() {
            return Err(OscError::BufferTooSmall);
        }
        self.buf[self.len..end].copy_from_slice(b);
        self.len = end;
        Ok(())
    }

    /// An OSC string: the bytes, a NUL, padded with NULs to a multiple of 4.
    fn string(&mut self, parts: &[&str]) -> Result<(), OscError> {
        let mut n = 0;
        for p in parts {
            self.bytes(p.as_bytes())?;
            n += p.len();
        }
        let pad = 4 - n % 4;
        self.bytes(&[0u8; 4][..pad])
    }
}

/// NTP time tag (seconds since 1900 in the high 32 bits, fraction in the low) of a
/// monotonic time given as Unix-epoch nanoseconds by the caller; `1` means "immediately".
pub fn ntp_time_tag(unix_nanos: Option<u64>) -> u64 {
    const UNIX_TO_NTP_SECS: u64 = 2_208_988_800;
    match unix_nanos {
        None => 1,
        Some(ns) => {
            let secs = ns / 1_000_000_000 + UNIX_TO_NTP_SECS;
            let frac = ((ns % 1_000_000_000) << 32) / 1_000_000_000;
            (secs << 32) | frac
        }
    }
}

/// Encodes the frame's joints as an OSC bundle with `time_tag` into `buf`.
pub fn encode_joints<'b>(
    frame: &PoseFrame,
    time_tag: u64,
    buf: &'b mut [u8],
) -> Result<&'b [u8], OscError> {
    let mut w = Writer { buf, len: 0 };
    w.string(&["#bundle"])?;
    w.bytes(&time_tag.to_be_bytes())?;
    for j in &frame.joints {
        let Some(name) = JOINT_NAMES.get(j.joint as usize) else {
            continue;
        };
        let size_at = w.len;
        w.bytes(&[0; 4])?;
        let start = w.len;
        w.string(&[JOINT_ADDRESS_PREFIX, name])?;
        w.string(&[",fffffff"])?;
        let q = j.orientation_xyzw_i16.map(|v| v as f32 / 32767.0);
        for v in j.position_mm.iter().chain(q.iter()) {
            w.bytes(&v.to_be_bytes())?;
        }
        let size = (w.len - start) as i32;
        w.buf[size_at..size_at + 4].copy_from_slice(&size.to_be_bytes());
    }
    let len = w.len;
    Ok(&w.buf[..len])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::JointSample;

    #[test]
    fn decodes_with_an_independent_osc_library() {
        let mut f = PoseFrame::new(3);
        for i in 0..19u8 {
            let _ = f.joints.push(JointSample {
                joint: i,
                position_mm: [i as f32, 1000.0 + i as f32, -2.5],
                orientation_xyzw_i16: [0, 0, 0, 32767],
                confidence: 255,
            });
        }
        let mut buf = [0u8; MAX_OSC_BYTES];
        let tag = ntp_time_tag(Some(1_700_000_000_500_000_000));
        let bytes = encode_joints(&f, tag, &mut buf).unwrap();
        assert_eq!(bytes.len(), 1328);
        let (rest, packet) = rosc::decoder::decode_udp(bytes).unwrap();
        assert!(rest.is_empty());
        let rosc::OscPacket::Bundle(b) = packet else {
            panic!("not a bundle")
        };
        assert_eq!(b.timetag.seconds, 1_700_000_000 + 2_208_988_800);
        assert_eq!(b.content.len(), 19);
        let rosc::OscPacket::Message(m) = &b.content[4] else {
            panic!("not a message")
        };
        assert_eq!(m.addr, "/democap/joint/Head");
        assert_eq!(m.args.len(), 7);
        assert_eq!(m.args[1], rosc::OscType::Float(1004.0));
        assert_eq!(m.args[6], rosc::OscType::Float(1.0));
        let mut small = [0u8; 100];
        assert_eq!(
            encode_joints(&f, 1, &mut small),
            Err(OscError::BufferTooSmall)
        );
    }
}
