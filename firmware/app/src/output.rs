//! Pose frames out: the UDP sender (unicast or multicast) and the box-side recorder, which
//! writes the datagram stream to disk on its own thread behind a bounded queue (a full queue
//! drops the frame and counts it; the loop never waits for the disk).

use std::io::Write as _;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

use democap_core::wire::{MAX_DATAGRAM_BYTES, PoseFrame, WireError, encode};

/// Outputs replaced by a configuration reload (SIGHUP); `None` fields stay as they are,
/// `Some(None)` turns that output off.
#[derive(Debug, Default)]
pub struct OutputSwap {
    pub sender: Option<Option<PoseSender>>,
    pub osc: Option<Option<PoseSender>>,
    pub record_dir: Option<std::path::PathBuf>,
}

/// Sends each pose frame as one datagram.
#[derive(Debug)]
pub struct PoseSender {
    socket: UdpSocket,
    destination: SocketAddr,
    pub sent: u64,
    pub errors: u64,
}

impl PoseSender {
    /// `multicast_ttl` applies when `destination` is a multicast group.
    pub fn new(destination: SocketAddr, multicast_ttl: u32) -> Result<Self, String> {
        let local: SocketAddr = if destination.is_ipv4() {
            ([0, 0, 0, 0], 0).into()
        } else {
            (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
        };
        let socket = UdpSocket::bind(local).map_err(|e| format!("UDP socket: {e}"))?;
        if destination.ip().is_multicast() {
            socket
                .set_multicast_ttl_v4(multicast_ttl)
                .map_err(|e| format!("multicast TTL {multicast_ttl}: {e}"))?;
        }
        Ok(Self {
            socket,
            destination,
            sent: 0,
            errors: 0,
        })
    }

    /// Sends one encoded datagram (see [`encode_frame`]); a send error is counted.
    pub fn send(&mut self, datagram: &[u8]) {
        match self.socket.send_to(datagram, self.destination) {
            Ok(_) => self.sent += 1,
            Err(_) => self.errors += 1,
        }
    }
}

/// Encodes a frame into the loop's datagram buffer.
pub fn encode_frame<'b>(
    flags: u16,
    frame: &PoseFrame,
    buf: &'b mut [u8; MAX_DATAGRAM_BYTES],
) -> Result<&'b [u8], WireError> {
    encode(flags, frame, buf)
}

type Record = ([u8; MAX_DATAGRAM_BYTES], u16);

/// Queue length between the loop and the recorder thread (about 8 s at 30 Hz).
const RECORDER_QUEUE: usize = 256;

/// The box-side recorder: `<dir>/democap-<unix seconds>.dmcp`, records of a u16 LE length
/// and a datagram.
#[derive(Debug)]
pub struct Recorder {
    sender: Option<SyncSender<Record>>,
    thread: Option<JoinHandle<Result<u64, String>>>,
    pub path: PathBuf,
    pub queued: u64,
    pub drops: u64,
}

fn write_records(path: &Path, rx: Receiver<Record>) -> Result<u64, String> {
    let file = std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let mut n = 0u64;
    for (buf, len) in rx {
        w.write_all(&len.to_le_bytes())
            .and_then(|_| w.write_all(&buf[..len as usize]))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        n += 1;
        if n.is_multiple_of(30) {
            w.flush().map_err(|e| format!("{}: {e}", path.display()))?;
        }
    }
    w.flush().map_err(|e| format!("{}: {e}", path.display()))?;
    w.get_ref()
        .sync_all()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(n)
}

impl Recorder {
    pub fn start(dir: &Path, unix_secs: u64) -> Result<Self, String> {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let path = dir.join(format!("democap-{unix_secs}.dmcp"));
        let (tx, rx) = sync_channel::<Record>(RECORDER_QUEUE);
        let p = path.clone();
        let thread = std::thread::Builder::new()
            .name("democap-recorder".into())
            .spawn(move || write_records(&p, rx))
            .map_err(|e| format!("cannot start the recorder thread: {e}"))?;
        Ok(Self {
            sender: Some(tx),
            thread: Some(thread),
            path,
            queued: 0,
            drops: 0,
        })
    }

    /// Queues a datagram; drops and counts it when the queue is full.
    pub fn record(&mut self, datagram: &[u8]) {
        let Some(tx) = &self.sender else { return };
        let mut buf = [0u8; MAX_DATAGRAM_BYTES];
        let n = datagram.len().min(MAX_DATAGRAM_BYTES);
        buf[..n].copy_from_slice(&datagram[..n]);
        match tx.try_send((buf, n as u16)) {
            Ok(()) => self.queued += 1,
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => self.drops += 1,
        }
    }

    /// Stops, flushes and returns the number of records written.
    pub fn stop(mut self) -> Result<u64, String> {
        self.sender.take();
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err("the recorder thread panicked".into()),
            None => Ok(0),
        }
    }
}
