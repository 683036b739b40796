//! Board profiles (`board/profiles/*.toml`): which GPIO chip and lines drive the trigger, an
//! optional loop-back input to measure the trigger's jitter, the status LED, and which USB 3
//! ports sit on which controller.

use serde::Deserialize;

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BoardProfile {
    pub name: String,
    /// GPIO chip, by label (stable across kernels) as `gpiodetect` shows it.
    pub gpiochip_label: String,
    /// Line offset of the trigger output on that chip.
    pub trigger_line: u32,
    /// The header pin of the trigger output, for wiring (docs/wiring.md).
    pub trigger_header_pin: u8,
    /// An input line wired back from the trigger output, to measure edge jitter.
    #[serde(default)]
    pub loopback_line: Option<u32>,
    #[serde(default)]
    pub status_led_line: Option<u32>,
    /// USB 3 ports: sysfs port path prefix -> controller, so cameras can be spread.
    #[serde(default)]
    pub usb3_ports: Vec<UsbPort>,
    /// Whether these line numbers were checked on a real board.
    pub verified_on_hardware: bool,
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct UsbPort {
    pub port_path: String,
    pub controller: String,
}

/// The shipped profiles, by file name.
pub const PROFILES: [(&str, &str); 3] = [
    ("rpi5", include_str!("../profiles/rpi5.toml")),
    (
        "jetson-orin-nano",
        include_str!("../profiles/jetson-orin-nano.toml"),
    ),
    ("rock5b", include_str!("../profiles/rock5b.toml")),
];

impl BoardProfile {
    pub fn from_toml(text: &str) -> Result<Self, String> {
        let p: BoardProfile = toml::from_str(text).map_err(|e| e.to_string())?;
        let lines = [Some(p.trigger_line), p.loopback_line, p.status_led_line];
        for (i, a) in lines.iter().enumerate() {
            for b in lines.iter().skip(i + 1) {
                if a.is_some() && a == b {
                    return Err(format!("{}: a GPIO line is used twice", p.name));
                }
            }
        }
        Ok(p)
    }

    /// A shipped profile by name.
    pub fn builtin(name: &str) -> Result<Self, String> {
        let (_, text) = PROFILES.iter().find(|(n, _)| *n == name).ok_or_else(|| {
            let names: Vec<&str> = PROFILES.iter().map(|(n, _)| *n).collect();
            format!("no board profile '{name}' (known: {})", names.join(", "))
        })?;
        Self::from_toml(text).map_err(|e| format!("profile {name}: {e}"))
    }
}
