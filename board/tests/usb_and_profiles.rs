//! Camera discovery against a fake sysfs tree (the kernel's layout, made in a temp dir),
//! and the shipped board profiles.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::path::Path;

use democap_board::profile::{BoardProfile, PROFILES};
use democap_board::usb::enumerate;

fn write(p: &Path, text: &str) {
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(p, text).unwrap();
}

#[test]
fn finds_d415s_with_port_serial_speed_and_nodes() {
    let root = std::env::temp_dir().join(format!("democap-sysfs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let dev = root.join("bus/usb/devices");
    // Two D415s (one on USB 2), a mouse, and an interface directory.
    write(&dev.join("2-1.3/idVendor"), "8086\n");
    write(&dev.join("2-1.3/idProduct"), "0ad3\n");
    write(&dev.join("2-1.3/serial"), "823112060123\n");
    write(&dev.join("2-1.3/speed"), "5000\n");
    std::fs::create_dir_all(dev.join("2-1.3/2-1.3:1.0/video4linux/video2")).unwrap();
    std::fs::create_dir_all(dev.join("2-1.3/2-1.3:1.0/video4linux/video0")).unwrap();
    write(&dev.join("1-1/idVendor"), "8086\n");
    write(&dev.join("1-1/idProduct"), "0ad3\n");
    write(&dev.join("1-1/serial"), "823112060999\n");
    write(&dev.join("1-1/speed"), "480\n");
    write(&dev.join("1-2/idVendor"), "046d\n");
    write(&dev.join("1-2/idProduct"), "c077\n");
    write(&dev.join("2-1.3:1.0/idVendor"), "8086\n");
    let cams = enumerate(&root);
    assert_eq!(cams.len(), 2);
    assert_eq!(cams[0].port_path, "1-1");
    assert!(!cams[0].is_usb3(), "USB 2 must be noticed");
    assert_eq!(cams[1].serial, "823112060123");
    assert!(cams[1].is_usb3());
    assert_eq!(cams[1].depth_nodes, vec!["/dev/video0", "/dev/video2"]);
    assert!(enumerate(Path::new("/nonexistent")).is_empty());
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn shipped_profiles_parse_and_bad_ones_are_refused() {
    for (name, _) in PROFILES {
        let p = BoardProfile::builtin(name).unwrap();
        assert!(!p.name.is_empty());
    }
    assert_eq!(BoardProfile::builtin("rpi5").unwrap().trigger_line, 17);
    assert!(
        BoardProfile::builtin("rpi4")
            .unwrap_err()
            .contains("known: rpi5")
    );
    let twice = PROFILES[0]
        .1
        .replace("loopback_line = 27", "loopback_line = 17");
    assert!(
        BoardProfile::from_toml(&twice)
            .unwrap_err()
            .contains("used twice")
    );
    let typo = PROFILES[0].1.replace("trigger_line", "triger_line");
    assert!(
        BoardProfile::from_toml(&typo)
            .unwrap_err()
            .contains("triger_line")
    );
}
