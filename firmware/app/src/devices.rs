//! `democap devices`: the cameras on the bus and the board profile's GPIO lines.

use democap_board::profile::BoardProfile;
use democap_board::usb::{enumerate, sysfs_root};

use crate::AppError;

#[derive(clap::Args, Debug, Clone)]
pub struct DevicesArgs {
    /// Board profile (rpi5, jetson-orin-nano, rock5b).
    #[arg(long, default_value = "rpi5")]
    pub profile: String,
}

/// What the camera says of itself over the hardware monitor: firmware, optical serial,
/// shutter, sync mode, temperatures, the factory calibration of the default mode; or why it
/// cannot be asked (each line names the problem, the listing goes on).
fn identity_lines(c: &democap_board::usb::UsbCamera) -> Vec<String> {
    let nodes = match democap_board::bringup::find_nodes(c) {
        Ok(n) => n,
        Err(e) => return vec![format!("nodes: {e}")],
    };
    let mut out = vec![format!(
        "nodes: depth {} (metadata {}), IR {} (metadata {})",
        nodes.depth.display(),
        nodes
            .depth_meta
            .as_ref()
            .map_or("none".into(), |p| p.display().to_string()),
        nodes.ir.display(),
        nodes
            .ir_meta
            .as_ref()
            .map_or("none".into(), |p| p.display().to_string()),
    )];
    let mut hwm = match democap_board::bringup::open_hwm(c, &nodes.depth) {
        Ok(h) => h,
        Err(e) => {
            out.push(e);
            return out;
        }
    };
    let via = hwm.transport().name();
    match hwm.device_info() {
        Ok(info) => {
            let f = info.firmware;
            out.push(format!(
                "firmware {}.{}.{}.{}, optical serial {}, {} shutter (over {via})",
                f[0],
                f[1],
                f[2],
                f[3],
                info.optical_serial
                    .iter()
                    .map(|b| format!("{b:02x}"))
                    .collect::<String>(),
                match info.shutter_type {
                    1 => "rolling",
                    2 => "global",
                    _ => "unknown",
                }
            ));
        }
        Err(e) => out.push(format!("identity: {e}")),
    }
    match hwm.depth_calibration() {
        Ok(t) => match t.intrinsics(848, 480) {
            Some(m) => out.push(format!(
                "factory calibration: baseline {:.2} mm; 848x480 fx {:.1} fy {:.1} ppx {:.1} ppy {:.1} px",
                t.baseline_mm, m.fx, m.fy, m.ppx, m.ppy
            )),
            None => out.push(format!(
                "factory calibration: baseline {:.2} mm; no 848x480 entry",
                t.baseline_mm
            )),
        },
        Err(e) => out.push(format!("factory calibration: {e}")),
    }
    match hwm.sync_mode() {
        Ok(m) => out.push(format!(
            "sync mode {m} ({})",
            match m {
                0 => "default: free-running",
                1 => "master",
                2 => "slave: follows the trigger",
                _ => "unknown",
            }
        )),
        Err(e) => out.push(format!("sync mode: {e}")),
    }
    out
}

fn rusb_hotplug() -> bool {
    democap_board::usb::has_hotplug()
}

pub fn devices(args: &DevicesArgs) -> Result<(), AppError> {
    let profile = BoardProfile::builtin(&args.profile).map_err(AppError::Config)?;
    let cams = enumerate(&sysfs_root());
    if cams.is_empty() {
        println!(
            "no D415 found (looked for USB 8086:0ad3 under {})",
            sysfs_root().display()
        );
    }
    for (i, c) in cams.iter().enumerate() {
        println!(
            "camera {i}: port {} serial {} {} nodes {}",
            c.port_path,
            if c.serial.is_empty() { "?" } else { &c.serial },
            if c.is_usb3() {
                format!("USB3 ({} Mbit/s)", c.speed_mbps)
            } else {
                format!(
                    "USB2 ({} Mbit/s): only low-bandwidth modes, use a USB 3 port",
                    c.speed_mbps
                )
            },
            if c.depth_nodes.is_empty() {
                "none (uvcvideo not bound?)".to_string()
            } else {
                c.depth_nodes.join(" ")
            }
        );
    }
    // libusb's view (the hardware-monitor transport and hot-plug use it).
    match democap_board::usb::enumerate_rusb(&sysfs_root()) {
        Ok(seen) => println!(
            "libusb: {} D415 {}; hot-plug {}",
            seen.len(),
            seen.iter()
                .map(|c| c.port_path.as_str())
                .collect::<Vec<_>>()
                .join(" "),
            if rusb_hotplug() {
                "events"
            } else {
                "by polling sysfs"
            }
        ),
        Err(e) => println!("libusb: {e} (hot-plug falls back to polling sysfs)"),
    }
    for (i, c) in cams.iter().enumerate() {
        for line in identity_lines(c) {
            println!("camera {i}: {line}");
        }
    }
    println!(
        "board {}: GPIO chip '{}', trigger line {} (header pin {}), loop-back {}, status LED {}{}",
        profile.name,
        profile.gpiochip_label,
        profile.trigger_line,
        profile.trigger_header_pin,
        profile
            .loopback_line
            .map_or("none".into(), |l| l.to_string()),
        profile
            .status_led_line
            .map_or("none".into(), |l| l.to_string()),
        if profile.verified_on_hardware {
            ""
        } else {
            " (line numbers not yet verified on this board)"
        }
    );
    Ok(())
}
