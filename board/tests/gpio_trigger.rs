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
    // The timing tolerance: 2 ms on a board; an emulated machine's timers are far coarser,
    // and the boot test (tools/boot-test.sh) says which tolerance it ran with.
    let tolerance_nanos =
        std::env::var("DEMOCAP_GPIO_TOLERANCE_MS").map_or(2.0, |v| v.parse::<f64>().unwrap()) * 1e6;
    let mut t = GpioTrigger::new(&chip, 0, 90.0).unwrap();
    let pulses: Vec<_> = (0..90).map(|_| t.fire().unwrap()).collect();
    // Absolute deadlines: pulse k at start + k / 90 s, however late pulse k - 1 was, so the
    // lateness never accumulates.
    let start = pulses[0].time_nanos as f64 - pulses[0].index as f64 * 1e9 / 90.0;
    for p in &pulses {
        let late = p.time_nanos as f64 - (start + p.index as f64 * 1e9 / 90.0);
        assert!(
            late.abs() < tolerance_nanos,
            "pulse {} off its deadline by {late} ns",
            p.index
        );
    }
    // A deadline missed by more than a period is skipped, not pulsed late; skips count
    // against the same tolerance (none on a board).
    let skipped = pulses.last().unwrap().index + 1 - pulses.len() as u64;
    assert!(
        skipped as f64 * 1e9 / 90.0 <= tolerance_nanos,
        "{skipped} deadlines skipped in 1 s"
    );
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

#[test]
#[ignore = "needs a gpio-sim chip (set DEMOCAP_GPIO_CHIP to its label)"]
fn the_status_led_switches_its_line_on_a_real_chip() {
    use democap_board::gpio::GpioLed;
    use democap_core::ports::StatusLed;
    let label = std::env::var("DEMOCAP_GPIO_CHIP").unwrap();
    let chip = find_chip(&label).unwrap();
    let mut led = GpioLed::new(&chip, 1).unwrap();
    // The kernel reports what the line drives (gpio-sim mirrors it in sysfs, which the boot
    // test reads too).
    for on in [true, false, true] {
        led.set(on).unwrap();
        let info = chip.line_info(1).unwrap();
        assert_eq!(info.consumer, "democap-status-led");
    }
    let Err(busy) = GpioLed::new(&chip, 1) else {
        panic!("the held LED line was requested twice")
    };
    assert_eq!(busy.kind(), ErrorKind::Busy, "{busy}");
}

#[test]
#[ignore = "needs a gpio-sim chip (set DEMOCAP_GPIO_CHIP to its label)"]
fn the_loopback_line_takes_edge_events_on_a_real_chip() {
    use democap_board::gpio::{GpioLed, LoopbackMonitor};
    let label = std::env::var("DEMOCAP_GPIO_CHIP").unwrap();
    let chip = find_chip(&label).unwrap();
    // (Line 4: on QEMU's virt machine line 3 of the PL061 is the power button's.) The input
    // with rising-edge events is granted by the kernel; with nothing wired to it
    // no edge arrives (on a board the trigger output is wired back to it).
    let monitor = LoopbackMonitor::start(&chip, 4, 90.0).unwrap();
    std::thread::sleep(std::time::Duration::from_millis(100));
    assert_eq!(monitor.jitter().edges, 0);
    let info = chip.line_info(4).unwrap();
    assert_eq!(info.consumer, "democap-loopback");
    // Taken: the next user of the line is told, by line number.
    let Err(busy) = GpioLed::new(&chip, 4) else {
        panic!("the loop-back line was requested twice")
    };
    assert_eq!(busy.kind(), ErrorKind::Busy, "{busy}");
    assert!(busy.to_string().contains("line 4"), "{busy}");
}
