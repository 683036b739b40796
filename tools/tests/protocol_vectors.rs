//! The committed protocol test vectors are current and the decoder honours them.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::path::Path;

use democap_core::wire::{PoseFrame, WireError, decode};
use democap_tools::protocol_vectors::{VECTORS_PATH, build};

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

#[test]
fn vectors_are_current_and_decode() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(VECTORS_PATH);
    let text = std::fs::read_to_string(&path).unwrap();
    let committed: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(
        committed,
        build().unwrap(),
        "{VECTORS_PATH} is stale: run `cargo run -p democap-tools --bin democap-golden`"
    );
    let mut typical = None;
    for v in committed["frames"].as_array().unwrap() {
        let d = decode(&unhex(v["hex"].as_str().unwrap())).unwrap();
        let expect: PoseFrame = serde_json::from_value(v["frame"].clone()).unwrap();
        assert_eq!(d.frame, expect);
        assert_eq!(d.flags as u64, v["flags"].as_u64().unwrap());
        if v["name"] == "typical" {
            typical = Some(expect);
        }
    }
    for v in committed["rejected"].as_array().unwrap() {
        let e = decode(&unhex(v["hex"].as_str().unwrap())).unwrap_err();
        let name = match e {
            WireError::BadMagic => "BadMagic",
            WireError::UnsupportedVersion { .. } => "UnsupportedVersion",
            WireError::Truncated => "Truncated",
            WireError::TrailingBytes => "TrailingBytes",
            WireError::Malformed => "Malformed",
            WireError::BufferTooSmall => "BufferTooSmall",
        };
        assert_eq!(name, v["error"].as_str().unwrap(), "{}", v["name"]);
    }
    for v in committed["accepted_newer_minor"].as_array().unwrap() {
        let d = decode(&unhex(v["hex"].as_str().unwrap())).unwrap();
        assert_eq!(d.minor, 1);
        assert_eq!(Some(d.frame), typical);
    }
}

/// Stable stand-in for the fuzz target (fuzz/, nightly only): 200,000 mutated datagrams
/// through the decoder, which must return, never panic.
#[test]
fn mutated_datagrams_never_panic() {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .join(VECTORS_PATH),
    )
    .unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let seeds: Vec<Vec<u8>> = v["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| unhex(f["hex"].as_str().unwrap()))
        .collect();
    let mut rng = democap_sim::rng::Rng::new(99);
    let mut accepted = 0;
    for i in 0..200_000 {
        let mut d = seeds[i % seeds.len()].clone();
        for _ in 0..1 + rng.below(4) {
            match rng.below(3) {
                0 if !d.is_empty() => {
                    let k = rng.below(d.len() as u64) as usize;
                    d[k] = rng.next_u64() as u8;
                }
                1 => d.truncate(rng.below(d.len() as u64 + 1) as usize),
                _ => d.push(rng.next_u64() as u8),
            }
        }
        if decode(&d).is_ok() {
            accepted += 1;
        }
    }
    assert!(
        accepted > 0,
        "some mutations (e.g. of a position byte) stay valid"
    );
}
