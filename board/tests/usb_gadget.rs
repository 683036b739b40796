//! democap's USB side (sysfs and libusb discovery, the bulk transport, hot-plug events)
//! against a real kernel USB device: an emulated "D415" made with the kernel's gadget
//! framework on dummy_hcd (the boot test builds it in its arm64 guest: VID:PID 8086:0ad3,
//! super speed, one Loopback function whose bulk OUT comes back on bulk IN). Ignored where no
//! such device is set up: set `DEMOCAP_FAKE_D415_GADGET` to its configfs folder.
//!
//! What this exercises for real: libusb's start-up, device list, descriptors, string
//! descriptors, open, claiming an interface, bulk transfers both ways, its hot-plug
//! callbacks; the sysfs enumeration of the same device; the HWM client over a reply that
//! is garbage (the loop-back echoes the request). What it cannot: a D415's interface 5 and
//! its answers, uvcvideo's nodes.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use democap_board::d415::{Hwm, HwmError};
use democap_board::usb::{BulkTransport, BusChange, BusWatcher, enumerate, enumerate_rusb};

fn gadget() -> PathBuf {
    PathBuf::from(std::env::var_os("DEMOCAP_FAKE_D415_GADGET").expect("DEMOCAP_FAKE_D415_GADGET"))
}

fn udc(g: &Path, name: &str) {
    std::fs::write(g.join("UDC"), format!("{name}\n")).unwrap();
}

#[test]
#[ignore = "needs an emulated D415 gadget (DEMOCAP_FAKE_D415_GADGET), made by the boot test"]
fn an_emulated_d415_is_found_opened_and_watched_through_libusb() {
    let g = gadget();
    let udc_name = std::fs::read_to_string(g.join("UDC"))
        .unwrap()
        .trim()
        .to_string();
    assert!(!udc_name.is_empty(), "the gadget is not bound to a UDC");
    let sysfs = Path::new("/sys");
    // sysfs and libusb see the same camera: port path, serial, super speed.
    let by_sysfs = enumerate(sysfs);
    assert_eq!(by_sysfs.len(), 1, "{by_sysfs:?}");
    let cam = &by_sysfs[0];
    assert_eq!(cam.serial, "DEMOCAPFAKE01");
    assert!(cam.is_usb3(), "{cam:?}");
    let by_libusb = enumerate_rusb(sysfs).unwrap();
    assert_eq!(by_libusb.len(), 1, "{by_libusb:?}");
    assert_eq!(by_libusb[0].port_path, cam.port_path);
    assert_eq!(by_libusb[0].serial, "DEMOCAPFAKE01");
    assert_eq!(by_libusb[0].speed_mbps, 5000);
    // Not a real D415: no interface 5, said by name.
    let e = BulkTransport::open(&cam.port_path).unwrap_err();
    assert!(e.contains("interface 5 has no bulk endpoint pair"), "{e}");
    // Its loop-back interface: a request goes out on bulk OUT and comes back on bulk IN, so
    // the "reply" echoes the request, which the HWM client refuses as the garbage it is.
    let transport = BulkTransport::open_interface(&cam.port_path, 0).unwrap();
    let mut hwm = Hwm::new(transport);
    match hwm.device_info() {
        Err(HwmError::Protocol { command, .. }) => assert_eq!(command, "GVD"),
        other => panic!("an echoed request taken as a reply: {other:?}"),
    }
    drop(hwm);
    // Hot-plug through libusb's events: unbound from its controller the camera leaves,
    // bound again it arrives.
    let mut watcher = BusWatcher::new(sysfs, Duration::from_millis(500), true);
    assert_eq!(watcher.mode, "libusb hot-plug");
    assert_eq!(watcher.check().len(), 1);
    udc(&g, "");
    let wait = |watcher: &mut BusWatcher, want: &dyn Fn(&BusChange) -> bool| {
        let start = Instant::now();
        loop {
            let changes = watcher.changes();
            if changes.iter().any(want) {
                return start.elapsed();
            }
            assert!(start.elapsed() < Duration::from_secs(20), "no change seen");
        }
    };
    let left = wait(
        &mut watcher,
        &|c| matches!(c, BusChange::Left { port_path } if *port_path == cam.port_path),
    );
    udc(&g, &udc_name);
    let back = wait(
        &mut watcher,
        &|c| matches!(c, BusChange::Arrived(c) if c.serial == "DEMOCAPFAKE01"),
    );
    eprintln!(
        "emulated D415 at {}: found by sysfs and libusb, bulk loop-back answered, left after {left:?}, back after {back:?}",
        cam.port_path
    );
}
