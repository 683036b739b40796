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
    if !cams.is_empty() {
        println!(
            "firmware, optical serial and factory calibration: read over the HWM transport, \
             which this build does not have yet"
        );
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
