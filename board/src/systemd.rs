//! systemd's notification protocol (`sd_notify`), without libsystemd: one datagram of
//! `KEY=VALUE` lines to the socket named by `$NOTIFY_SOCKET` (a path, or `@name` for the
//! abstract namespace). The service unit uses `Type=notify` and `WatchdogSec=`: the box says
//! `READY=1` once its loop runs, `WATCHDOG=1` from the loop at half the watchdog interval
//! (the caller decides whether the loop is healthy)
//! (`$WATCHDOG_USEC`), `STATUS=...` on a state change and `STOPPING=1` on the way out.
//!
//! Without `$NOTIFY_SOCKET` (not started by systemd) every call does nothing. Sending never
//! blocks and never allocates: the socket is connected once at start-up and each message is
//! a caller's byte string.

use std::io;
use std::os::unix::net::UnixDatagram;
use std::time::Duration;

/// A connection to systemd's notification socket, or nothing when there is none.
#[derive(Debug)]
pub struct Notifier {
    socket: Option<UnixDatagram>,
    watchdog: Option<Duration>,
}

impl Notifier {
    /// From `$NOTIFY_SOCKET` and `$WATCHDOG_USEC` (honouring `$WATCHDOG_PID` when set: the
    /// watchdog is ours only if it names this process).
    pub fn from_env() -> io::Result<Self> {
        let socket = match std::env::var_os("NOTIFY_SOCKET") {
            None => None,
            Some(path) => Some(connect(&path.to_string_lossy())?),
        };
        let ours = std::env::var("WATCHDOG_PID")
            .ok()
            .and_then(|p| p.parse::<u32>().ok())
            .is_none_or(|pid| pid == std::process::id());
        let watchdog = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|u| u.parse::<u64>().ok())
            .filter(|u| *u > 0 && ours)
            .map(Duration::from_micros);
        Ok(Self { socket, watchdog })
    }

    /// A notifier that does nothing.
    pub fn none() -> Self {
        Self {
            socket: None,
            watchdog: None,
        }
    }

    /// Whether systemd is listening.
    pub fn is_active(&self) -> bool {
        self.socket.is_some()
    }

    /// How often to send `WATCHDOG=1`: half of systemd's interval, when it set one.
    pub fn watchdog_interval(&self) -> Option<Duration> {
        self.watchdog.map(|w| w / 2)
    }

    /// Sends one message (`b"READY=1"`, `b"WATCHDOG=1"`, `b"STATUS=..."`, ...).
    pub fn notify(&self, message: &[u8]) -> io::Result<()> {
        match &self.socket {
            Some(s) => s.send(message).map(|_| ()),
            None => Ok(()),
        }
    }
}

fn connect(path: &str) -> io::Result<UnixDatagram> {
    let socket = UnixDatagram::unbound()?;
    socket.set_nonblocking(true)?;
    if let Some(name) = path.strip_prefix('@') {
        use std::os::linux::net::SocketAddrExt;
        let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())?;
        socket.connect_addr(&addr)?;
    } else {
        socket
            .connect(path)
            .map_err(|e| io::Error::new(e.kind(), format!("NOTIFY_SOCKET {path}: {e}")))?;
    }
    Ok(socket)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn messages_reach_the_socket_and_nothing_happens_without_one() {
        let dir = std::env::temp_dir().join(format!("democap-notify-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify");
        let _ = std::fs::remove_file(&path);
        let rx = UnixDatagram::bind(&path).unwrap();
        let n = Notifier {
            socket: Some(connect(&path.to_string_lossy()).unwrap()),
            watchdog: Some(Duration::from_secs(10)),
        };
        assert!(n.is_active());
        assert_eq!(n.watchdog_interval(), Some(Duration::from_secs(5)));
        n.notify(b"READY=1").unwrap();
        n.notify(b"WATCHDOG=1").unwrap();
        let mut buf = [0u8; 64];
        let k = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"READY=1");
        let k = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"WATCHDOG=1");
        let none = Notifier::none();
        assert!(!none.is_active());
        none.notify(b"READY=1").unwrap();
        let e = connect(&dir.join("absent").to_string_lossy()).unwrap_err();
        assert!(e.to_string().contains("absent"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
