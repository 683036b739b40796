//! Byte-level test vectors of protocol v1 (docs/protocol.md), committed as
//! `tests/protocol/v1_vectors.json` and checked by the Rust and Python tests.

use democap_core::body::{JOINT_COUNT, MARKER_COUNT};
use democap_core::wire::{
    CameraHealth, FLAG_INCOMPLETE, FLAG_SIMULATED, FLAG_SIMULATED_TRUTH, HEADER_BYTES, JointSample,
    MAX_CAMERAS, MAX_DATAGRAM_BYTES, MarkerSample, PoseFrame, Stamps, encode,
};
use serde_json::{Value, json};

/// Where the vectors live, relative to the workspace root.
pub const VECTORS_PATH: &str = "tests/protocol/v1_vectors.json";

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn frames() -> Vec<(&'static str, u16, PoseFrame)> {
    let empty = PoseFrame::new(0);
    let mut typical = PoseFrame::new(1234);
    typical.stamps = Stamps {
        trigger_nanos: 5_000_000_123,
        last_frame_offset_nanos: 9_800_000,
        solved_offset_nanos: 14_250_000,
        sent_offset_nanos: 14_300_500,
    };
    for (i, status) in [0u8, 0, 1, 2].iter().enumerate() {
        let _ = typical.cameras.push(CameraHealth {
            camera_id: i as u8,
            status: *status,
            observations: [17, 21, 9, 0][i],
            exposure_offset_nanos: [750_000, 749_980, 752_010, -1][i],
        });
    }
    let _ = typical.markers.push(MarkerSample {
        label: 0,
        position_mm: [12.5, 1701.25, -33.0],
        confidence: 250,
        camera_mask: 0b0011,
    });
    let _ = typical.markers.push(MarkerSample {
        label: 52,
        position_mm: [-180.0, 990.5, 101.75],
        confidence: 17,
        camera_mask: 0,
    });
    let _ = typical.joints.push(JointSample {
        joint: 0,
        position_mm: [0.0, 950.0, 0.0],
        orientation_xyzw_i16: [0, 0, 0, 32767],
        confidence: 255,
    });
    let _ = typical.joints.push(JointSample {
        joint: 18,
        position_mm: [95.5, 35.0, 140.25],
        orientation_xyzw_i16: [-23170, 0, 0, 23170],
        confidence: 128,
    });
    let mut full = PoseFrame::new(u32::MAX);
    full.stamps = Stamps {
        trigger_nanos: u64::MAX,
        last_frame_offset_nanos: u32::MAX,
        solved_offset_nanos: u32::MAX,
        sent_offset_nanos: u32::MAX,
    };
    for c in 0..MAX_CAMERAS {
        let _ = full.cameras.push(CameraHealth {
            camera_id: c as u8,
            status: 4,
            observations: 255,
            exposure_offset_nanos: i32::MIN,
        });
    }
    for i in 0..MARKER_COUNT {
        let _ = full.markers.push(MarkerSample {
            label: i as u8,
            position_mm: [i as f32 * 10.5, -(i as f32), 2000.0],
            confidence: 255,
            camera_mask: 0xff,
        });
    }
    for i in 0..JOINT_COUNT {
        let _ = full.joints.push(JointSample {
            joint: i as u8,
            position_mm: [i as f32, 1000.0, -(i as f32) * 0.25],
            orientation_xyzw_i16: [i16::MIN, i16::MAX, i16::MIN, i16::MAX],
            confidence: 1,
        });
    }
    vec![
        ("empty", 0, empty),
        (
            "typical",
            FLAG_SIMULATED | FLAG_SIMULATED_TRUTH | FLAG_INCOMPLETE,
            typical,
        ),
        ("worst_case", FLAG_SIMULATED, full),
    ]
}

/// All vectors: frames with their bytes, and datagrams a reader must reject or accept.
pub fn build() -> Result<Value, String> {
    let mut good = Vec::new();
    let mut typical_bytes = Vec::new();
    for (name, flags, frame) in frames() {
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let bytes = encode(flags, &frame, &mut buf)
            .map_err(|e| format!("{name}: {e}"))?
            .to_vec();
        if name == "typical" {
            typical_bytes = bytes.clone();
        }
        good.push(json!({
            "name": name,
            "flags": flags,
            "minor": 0,
            "frame": serde_json::to_value(&frame).map_err(|e| e.to_string())?,
            "hex": hex(&bytes),
        }));
    }
    let t = &typical_bytes;
    let mut bad_magic = t.clone();
    bad_magic[0] = b'X';
    let mut major2 = t.clone();
    major2[4] = 2;
    let mut trailing = t.clone();
    trailing.push(0);
    let mut junk_payload = t[..HEADER_BYTES].to_vec();
    junk_payload.extend([0xff; 12]);
    junk_payload[8..10].copy_from_slice(&12u16.to_le_bytes());
    let mut minor1 = t.clone();
    minor1[5] = 1;
    minor1.extend([0x2a, 0x01]);
    let len = (minor1.len() - HEADER_BYTES) as u16;
    minor1[8..10].copy_from_slice(&len.to_le_bytes());
    Ok(json!({
        "protocol": "democap v1",
        "doc": "docs/protocol.md",
        "generator": "cargo run -p democap-tools --bin democap-golden",
        "frames": good,
        "rejected": [
            { "name": "bad_magic", "error": "BadMagic", "hex": hex(&bad_magic) },
            { "name": "major_2", "error": "UnsupportedVersion", "hex": hex(&major2) },
            { "name": "truncated", "error": "Truncated", "hex": hex(&t[..t.len() - 1]) },
            { "name": "header_only_short", "error": "Truncated", "hex": hex(&t[..7]) },
            { "name": "trailing_byte", "error": "TrailingBytes", "hex": hex(&trailing) },
            { "name": "garbage_payload", "error": "Malformed", "hex": hex(&junk_payload) },
        ],
        "accepted_newer_minor": [
            { "name": "typical_as_minor_1_with_an_appended_field", "same_frame_as": "typical", "hex": hex(&minor1) },
        ],
    }))
}
