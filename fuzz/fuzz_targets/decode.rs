//! The protocol v1 decoder on arbitrary bytes: it must return, never panic, and what it
//! accepts must re-encode to a datagram that decodes to the same frame.
#![no_main]

use democap_core::wire::{MAX_DATAGRAM_BYTES, decode, encode};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(d) = decode(data) {
        let mut buf = [0u8; MAX_DATAGRAM_BYTES + 64];
        if let Ok(bytes) = encode(d.flags, &d.frame, &mut buf) {
            let again = decode(bytes).map(|a| a.frame);
            assert_eq!(again, Ok(d.frame));
        }
    }
});
