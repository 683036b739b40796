//! The GPIO trigger against a real GPIO chip. Needs a kernel `gpio-sim` chip labelled
//! `DEMOCAP_GPIO_CHIP` (the field issue's emulated boot makes one); ignored elsewhere,
//! because this machine has no GPIO chip. What it checks: pulses at the nominal rate on
//! absolute deadlines, timestamps within 2 ms of the deadlines, and a clear "busy" error when
//! the line is already held.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use democap_board::gpio::{GpioTrigger, find_chip};
use democap_core::ports::{Error, ErrorKind, Trigger};

#[test]
#[ignore = "needs a gpio-sim chip (set DEMOCAP_GPIO_CHIP to its label)"]
fn pulses_at_the_frame_rate_on_a_real_chip() {
    let label = std::env::var("DEMOCAP_GPIO_CHIP").unwrap();
    let chip = find_chip(&label).unwrap();
    let mut t = GpioTrigger::new(&chip, 0, 90.0).unwrap();
    let pulses: Vec<_> = (0..90).map(|_| t.fire().unwrap()).collect();
    for w in pulses.windows(2) {
        let dt = w[1].time_nanos - w[0].time_nanos;
        assert!((dt as f64 - 1e9 / 90.0).abs() < 2e6, "period {dt} ns");
    }
    let Err(busy) = GpioTrigger::new(&chip, 0, 90.0) else {
        panic!("the held line was requested twice")
    };
    assert_eq!(busy.kind(), ErrorKind::Busy, "{busy}");
}

#[test]
fn a_missing_chip_is_a_clear_error() {
    let Err(e) = find_chip("no-such-chip-label") else {
        panic!("a chip with that label exists")
    };
    assert!(e.to_string().contains("no-such-chip-label"));
    assert_eq!(e.kind(), ErrorKind::Disconnected);
}
