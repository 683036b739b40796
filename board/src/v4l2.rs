//! The D415's depth function over V4L2 (uvcvideo): finding its depth, IR and metadata
//! nodes, setting the mode (`Z16 ` depth and `GREY` left IR at the configured size and
//! rate, metadata as `D4XX`), the controls the markers need, and [`D415Camera`], the
//! [`CameraSource`] that pairs each depth frame with its IR frame and their metadata.
//!
//! Pairing: a video buffer and its metadata buffer carry the same V4L2 sequence number (they
//! are two halves of one UVC frame); depth and IR are two streams with sequences of their
//! own, so they are paired by the camera's hardware frame counter from the metadata. Gaps in
//! a stream's sequence are frames the driver dropped, counted in [`StreamCounters`].
//!
//! The frames are lent straight from the driver's mmap buffers: [`CameraSource::next_frame`]
//! returns slices of the buffers it holds, and they go back to the driver on the next call.
//!
//! [`FrameStream`] is the seam for tests: [`V4l2Stream`] is the kernel's, [`FakeStream`]
//! replays scripted buffers (sequence, bytes, errors such as a node vanishing).

use std::collections::VecDeque;
use std::fmt;
use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

use democap_core::d415::parse_metadata;
use democap_core::frame::{DepthFrame, Intrinsics, IrFrame};
use democap_core::ports::{self, CameraFrame, CameraSource, ErrorKind, FrameMeta};
use v4l::video::Capture;

use crate::kernel::{self, BufInfo, MmapStream};

/// A camera adapter error: what failed, on which camera, and its kind.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CameraError {
    pub kind: ErrorKind,
    pub message: String,
}

impl CameraError {
    fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        Self {
            kind,
            message: message.into(),
        }
    }

    /// Maps an OS error of `what` on `node`: ENODEV/ENXIO/ESHUTDOWN (unplugged) are
    /// `Disconnected`, a timeout `Timeout`, EBUSY `Busy`.
    pub fn from_io(what: &str, node: &Path, e: &io::Error) -> Self {
        let kind = match (e.kind(), e.raw_os_error()) {
            (io::ErrorKind::TimedOut, _) => ErrorKind::Timeout,
            _ if kernel::is_unplugged(e) => ErrorKind::Disconnected,
            // A node that is gone from /dev when reopened.
            (_, Some(libc::ENOENT)) => ErrorKind::Disconnected,
            (_, Some(libc::EBUSY)) => ErrorKind::Busy,
            _ => ErrorKind::Other,
        };
        let hint = match kind {
            ErrorKind::Disconnected => " (the camera was unplugged or its node vanished)",
            ErrorKind::Busy => " (another program streams from it)",
            _ => "",
        };
        Self::new(kind, format!("{}: {what}: {e}{hint}", node.display()))
    }
}

impl fmt::Display for CameraError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for CameraError {}

impl ports::Error for CameraError {
    fn kind(&self) -> ErrorKind {
        self.kind
    }
}

/// One capture stream: a ring of driver buffers, one held by the caller at a time.
pub trait FrameStream: Send {
    /// Returns the held buffer to the driver and waits for the next.
    fn advance(&mut self, timeout: Duration) -> Result<BufInfo, CameraError>;
    /// The held buffer's bytes (cut to what the driver filled).
    fn bytes(&self) -> &[u8];
    /// Takes the held buffer out of the ring, to be given back with `requeue` (the next
    /// `advance` does not return it to the driver).
    fn detach(&mut self) -> Option<Lent>;
    /// Gives a detached buffer back to the driver.
    fn requeue(&mut self, lent: Lent) -> Result<(), CameraError>;
}

/// A buffer lent out of its stream's ring: the driver's own memory (no copy), or a test's.
#[derive(Debug)]
pub enum Lent {
    Mapped(kernel::Lease),
    Owned { words: Vec<u16>, len: usize },
}

impl Lent {
    pub fn bytes(&self) -> &[u8] {
        match self {
            Self::Mapped(l) => l.bytes(),
            Self::Owned { words, len } => {
                let all: &[u8] = bytemuck::cast_slice(words);
                &all[..(*len).min(all.len())]
            }
        }
    }
}

/// A V4L2 node streaming by mmap.
pub struct V4l2Stream {
    node: PathBuf,
    // Field order: the stream (its mappings and STREAMOFF) goes before the device closes.
    stream: MmapStream,
    _device: v4l::Device,
}

impl fmt::Debug for V4l2Stream {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("V4l2Stream")
            .field("node", &self.node)
            .field("stream", &self.stream)
            .finish()
    }
}

impl V4l2Stream {
    /// Opens a video capture node at `fourcc`, `width` x `height`, `fps`, with `buffers`
    /// driver buffers, and starts it.
    pub fn video(
        node: &Path,
        fourcc: [u8; 4],
        width: u32,
        height: u32,
        fps: u32,
        buffers: u32,
    ) -> Result<Self, CameraError> {
        let err = |what: &str, e: io::Error| CameraError::from_io(what, node, &e);
        let device = v4l::Device::with_path(node).map_err(|e| err("open", e))?;
        let want = v4l::Format::new(width, height, v4l::FourCC::new(&fourcc));
        let got = device.set_format(&want).map_err(|e| err("set format", e))?;
        if got.width != width || got.height != height || got.fourcc.repr != fourcc {
            return Err(CameraError::new(
                ErrorKind::Other,
                format!(
                    "{}: asked for {} {width}x{height}, the driver offers {} {}x{}",
                    node.display(),
                    String::from_utf8_lossy(&fourcc),
                    got.fourcc,
                    got.width,
                    got.height
                ),
            ));
        }
        let bytes_per_pixel = if &fourcc == b"Z16 " { 2 } else { 1 };
        if got.stride != width * bytes_per_pixel {
            return Err(CameraError::new(
                ErrorKind::Other,
                format!(
                    "{}: rows of {} bytes for {width} pixels (padded rows are not supported)",
                    node.display(),
                    got.stride
                ),
            ));
        }
        if fps > 0 {
            let params = v4l::video::capture::Parameters::with_fps(fps);
            device
                .set_params(&params)
                .map_err(|e| err("set frame rate", e))?;
        }
        Self::start(node, device, kernel::BUF_TYPE_VIDEO_CAPTURE, buffers)
    }

    /// Maps `buffers` driver buffers of `buf_type` and starts streaming.
    fn start(
        node: &Path,
        device: v4l::Device,
        buf_type: u32,
        buffers: u32,
    ) -> Result<Self, CameraError> {
        let err = |what: &str, e: io::Error| CameraError::from_io(what, node, &e);
        let mut stream = MmapStream::new(device.handle(), buf_type, buffers)
            .map_err(|e| err("request buffers", e))?;
        stream.start().map_err(|e| err("start streaming", e))?;
        Ok(Self {
            node: node.to_path_buf(),
            stream,
            _device: device,
        })
    }

    /// Opens a metadata node, sets its format (`D4XX` for the D415) and starts it.
    pub fn meta(node: &Path, fourcc: [u8; 4], buffers: u32) -> Result<Self, CameraError> {
        let err = |what: &str, e: io::Error| CameraError::from_io(what, node, &e);
        let device = v4l::Device::with_path(node).map_err(|e| err("open", e))?;
        let (got, _size) = kernel::set_meta_format(device.handle().fd(), fourcc)
            .map_err(|e| err("set metadata format", e))?;
        if got != fourcc {
            return Err(CameraError::new(
                ErrorKind::Other,
                format!(
                    "{}: metadata format {} refused (got {}): the kernel's uvcvideo needs D4XX \
                     support for 8086:0ad3 (Linux 6.5 or a patched driver)",
                    node.display(),
                    String::from_utf8_lossy(&fourcc),
                    String::from_utf8_lossy(&got)
                ),
            ));
        }
        Self::start(node, device, kernel::BUF_TYPE_META_CAPTURE, buffers)
    }

    pub fn node(&self) -> &Path {
        &self.node
    }

    pub fn buffers(&self) -> usize {
        self.stream.buffers()
    }

    /// Stops the stream, reporting a failure (dropping it stops it too, silently).
    pub fn stop(&mut self) -> Result<(), CameraError> {
        self.stream
            .stop()
            .map_err(|e| CameraError::from_io("stop streaming", &self.node, &e))
    }
}

impl FrameStream for V4l2Stream {
    fn advance(&mut self, timeout: Duration) -> Result<BufInfo, CameraError> {
        self.stream
            .dequeue(timeout)
            .map_err(|e| CameraError::from_io("dequeue", &self.node, &e))
    }

    fn bytes(&self) -> &[u8] {
        self.stream.bytes()
    }

    fn detach(&mut self) -> Option<Lent> {
        self.stream.detach().map(Lent::Mapped)
    }

    fn requeue(&mut self, lent: Lent) -> Result<(), CameraError> {
        match lent {
            Lent::Mapped(l) => self
                .stream
                .requeue(l)
                .map_err(|e| CameraError::from_io("queue a buffer", &self.node, &e)),
            Lent::Owned { .. } => Ok(()),
        }
    }
}

/// Replays scripted buffers (tests; a recorded session).
#[derive(Debug, Default)]
pub struct FakeStream {
    pub script: VecDeque<Result<(BufInfo, Vec<u16>), CameraError>>,
    held: Vec<u16>,
    held_len: usize,
    /// Buffers detached and not yet given back.
    pub lent: usize,
    /// Buffers given back.
    pub returned: usize,
    /// Wait this long in each `advance` (a camera's frame period, for tests that stream).
    pub pace: Option<Duration>,
}

impl FakeStream {
    /// A buffer of `bytes` (padded to an even length) with sequence `sequence`.
    pub fn push(&mut self, sequence: u32, timestamp_nanos: u64, bytes: &[u8]) {
        let mut words = vec![0u16; bytes.len().div_ceil(2)];
        for (i, b) in bytes.iter().enumerate() {
            let w = &mut words[i / 2];
            *w |= (*b as u16) << (8 * (i % 2));
        }
        self.script.push_back(Ok((
            BufInfo {
                index: 0,
                bytes_used: bytes.len() as u32,
                sequence,
                timestamp_nanos,
                damaged: false,
            },
            words,
        )));
    }

    pub fn push_error(&mut self, e: CameraError) {
        self.script.push_back(Err(e));
    }
}

impl FrameStream for FakeStream {
    fn advance(&mut self, _timeout: Duration) -> Result<BufInfo, CameraError> {
        if let Some(p) = self.pace {
            std::thread::sleep(p);
        }
        match self.script.pop_front() {
            Some(Ok((info, words))) => {
                self.held = words;
                self.held_len = info.bytes_used as usize;
                Ok(info)
            }
            Some(Err(e)) => Err(e),
            None => Err(CameraError::new(
                ErrorKind::Timeout,
                "fake stream: no buffer",
            )),
        }
    }

    fn bytes(&self) -> &[u8] {
        let all: &[u8] = bytemuck::cast_slice(&self.held);
        &all[..self.held_len.min(all.len())]
    }

    fn detach(&mut self) -> Option<Lent> {
        self.lent += 1;
        Some(Lent::Owned {
            words: std::mem::take(&mut self.held),
            len: std::mem::take(&mut self.held_len),
        })
    }

    fn requeue(&mut self, _lent: Lent) -> Result<(), CameraError> {
        self.lent = self.lent.saturating_sub(1);
        self.returned += 1;
        Ok(())
    }
}

/// What a camera's streams counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StreamCounters {
    /// Frames the driver dropped (sequence gaps), depth and IR together.
    pub driver_drops: u64,
    /// Frames without a partner (depth without its IR frame or the reverse), dropped here.
    pub unpaired: u64,
    /// Frames whose metadata was missing or unreadable (their time is the buffer's).
    pub metadata_missing: u64,
    /// Buffers the driver flagged as damaged, dropped.
    pub damaged: u64,
    /// Frames delivered.
    pub delivered: u64,
}

/// One video stream and its metadata stream.
#[derive(Debug)]
struct Channel<S> {
    video: S,
    meta: Option<S>,
    last_sequence: Option<u32>,
    /// The held video buffer's frame counter, mid-exposure (device µs) and buffer info.
    frame_counter: Option<u32>,
    mid_exposure_micros: Option<u32>,
    exposure_micros: u32,
    info: BufInfo,
    meta_sequence: Option<u32>,
}

impl<S: FrameStream> Channel<S> {
    fn new(video: S, meta: Option<S>) -> Self {
        Self {
            video,
            meta,
            last_sequence: None,
            frame_counter: None,
            mid_exposure_micros: None,
            exposure_micros: 0,
            info: BufInfo::default(),
            meta_sequence: None,
        }
    }

    /// The next undamaged video buffer and its metadata.
    fn advance(&mut self, timeout: Duration, c: &mut StreamCounters) -> Result<(), CameraError> {
        loop {
            let info = self.video.advance(timeout)?;
            if let Some(last) = self.last_sequence {
                c.driver_drops += u64::from(info.sequence.wrapping_sub(last).saturating_sub(1));
            }
            self.last_sequence = Some(info.sequence);
            if info.damaged {
                c.damaged += 1;
                continue;
            }
            self.info = info;
            self.frame_counter = None;
            self.mid_exposure_micros = None;
            self.read_meta(info.sequence, timeout, c)?;
            return Ok(());
        }
    }

    /// Reads the metadata stream up to the video buffer's sequence.
    fn read_meta(
        &mut self,
        sequence: u32,
        timeout: Duration,
        c: &mut StreamCounters,
    ) -> Result<(), CameraError> {
        let Some(meta) = self.meta.as_mut() else {
            c.metadata_missing += 1;
            return Ok(());
        };
        // Metadata of this frame already read ahead, or of a later one: this frame has none.
        if self
            .meta_sequence
            .is_some_and(|m| m.wrapping_sub(sequence) as i32 > 0)
        {
            c.metadata_missing += 1;
            return Ok(());
        }
        for _ in 0..8 {
            let m = meta.advance(timeout)?;
            self.meta_sequence = Some(m.sequence);
            let ahead = m.sequence.wrapping_sub(sequence) as i32;
            if ahead < 0 {
                continue; // metadata of a frame whose video buffer was dropped
            }
            if ahead > 0 {
                c.metadata_missing += 1;
                return Ok(());
            }
            match parse_metadata(meta.bytes()) {
                Ok(md) => {
                    self.frame_counter = md.frame_counter;
                    self.mid_exposure_micros = md.mid_exposure_device_micros();
                    self.exposure_micros = md.exposure_micros.unwrap_or(0);
                    if md.frame_counter.is_none() {
                        c.metadata_missing += 1;
                    }
                }
                Err(_) => c.metadata_missing += 1,
            }
            return Ok(());
        }
        c.metadata_missing += 1;
        Ok(())
    }

    /// Pairing key: the hardware frame counter, else the sequence.
    fn key(&self) -> u32 {
        self.frame_counter.unwrap_or(self.info.sequence)
    }
}

/// Extends the camera's 32-bit microsecond clock (wraps every ~71.6 min) to 64 bits.
#[derive(Clone, Copy, Debug, Default)]
struct Unwrap32 {
    last: Option<u32>,
    high: u64,
}

impl Unwrap32 {
    fn extend(&mut self, v: u32) -> u64 {
        if let Some(last) = self.last
            && v < last
            && last - v > u32::MAX / 2
        {
            self.high += 1 << 32;
        }
        self.last = Some(v);
        self.high + u64::from(v)
    }
}

/// A D415's depth and IR over V4L2, paired, with metadata: a [`CameraSource`].
#[derive(Debug)]
pub struct D415Camera<S: FrameStream> {
    id: u8,
    intrinsics: Intrinsics,
    depth_units_mm: f32,
    depth: Channel<S>,
    ir: Channel<S>,
    clock: Unwrap32,
    timeout: Duration,
    pub counters: StreamCounters,
}

/// Attempts to find a depth/IR pair before giving up on one call.
const PAIRING_ATTEMPTS: usize = 8;

impl<S: FrameStream> D415Camera<S> {
    /// `intrinsics` are the factory ones of the mode (table 25); `depth_units_mm` the depth
    /// scale (1.0 by default).
    pub fn new(
        id: u8,
        intrinsics: Intrinsics,
        depth_units_mm: f32,
        depth: (S, Option<S>),
        ir: (S, Option<S>),
        timeout: Duration,
    ) -> Self {
        Self {
            id,
            intrinsics,
            depth_units_mm,
            depth: Channel::new(depth.0, depth.1),
            ir: Channel::new(ir.0, ir.1),
            clock: Unwrap32::default(),
            timeout,
            counters: StreamCounters::default(),
        }
    }

    fn bad(&self, what: String) -> CameraError {
        CameraError::new(ErrorKind::BadFrame, format!("camera {}: {what}", self.id))
    }
}

impl<S: FrameStream> CameraSource for D415Camera<S> {
    type Error = CameraError;

    fn camera_id(&self) -> u8 {
        self.id
    }

    fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    fn next_frame(&mut self) -> Result<CameraFrame<'_>, CameraError> {
        let meta = self.pair()?;
        let size = self.intrinsics.size;
        let ir = IrFrame::new(size, self.ir.video.bytes())
            .map_err(|e| self.bad(format!("IR: {e:?}")))?;
        let words: &[u16] = bytemuck::try_cast_slice(self.depth.video.bytes())
            .map_err(|e| self.bad(format!("depth buffer not 2-byte aligned: {e}")))?;
        let depth = DepthFrame::new(size, self.depth_units_mm, words)
            .map_err(|e| self.bad(format!("depth: {e:?}")))?;
        Ok(CameraFrame { meta, ir, depth })
    }
}

/// A depth/IR pair whose buffers are lent out of the driver's rings (no copy) until given
/// back with [`D415Camera::give_back`].
#[derive(Debug)]
pub struct LentFrame {
    pub meta: FrameMeta,
    pub depth_units_mm: f32,
    depth: Lent,
    ir: Lent,
}

impl LentFrame {
    pub fn ir(&self) -> &[u8] {
        self.ir.bytes()
    }

    /// The depth pixels (checked aligned and complete when the frame was lent).
    pub fn depth(&self) -> &[u16] {
        bytemuck::try_cast_slice(self.depth.bytes()).unwrap_or(&[])
    }
}

impl<S: FrameStream> D415Camera<S> {
    /// The next depth/IR pair: sizes and alignment checked, metadata read, both held.
    fn pair(&mut self) -> Result<FrameMeta, CameraError> {
        let c = &mut self.counters;
        self.depth.advance(self.timeout, c)?;
        self.ir.advance(self.timeout, c)?;
        let mut paired = false;
        for _ in 0..PAIRING_ATTEMPTS {
            let ahead = self.ir.key().wrapping_sub(self.depth.key()) as i32;
            if ahead == 0 {
                paired = true;
                break;
            }
            c.unpaired += 1;
            if ahead < 0 {
                self.ir.advance(self.timeout, c)?;
            } else {
                self.depth.advance(self.timeout, c)?;
            }
        }
        if !paired {
            return Err(self.bad(format!(
                "depth and IR frames do not pair (frame counters {} and {})",
                self.depth.key(),
                self.ir.key()
            )));
        }
        let size = self.intrinsics.size;
        let depth_bytes = self.depth.video.bytes();
        let ir_bytes = self.ir.video.bytes();
        let (want_depth, want_ir) = (size.pixel_count() * 2, size.pixel_count());
        if depth_bytes.len() != want_depth || ir_bytes.len() != want_ir {
            let (d, i) = (depth_bytes.len(), ir_bytes.len());
            return Err(self.bad(format!(
                "short frame: depth {d} of {want_depth} bytes, IR {i} of {want_ir}"
            )));
        }
        if bytemuck::try_cast_slice::<u8, u16>(depth_bytes).is_err() {
            return Err(self.bad("depth buffer not 2-byte aligned".into()));
        }
        let mid = self
            .depth
            .mid_exposure_micros
            .map(|m| self.clock.extend(m))
            // Without metadata: the buffer's host time, in microseconds.
            .unwrap_or(self.depth.info.timestamp_nanos / 1000);
        self.counters.delivered += 1;
        Ok(FrameMeta {
            camera_id: self.id,
            frame_counter: self.depth.key(),
            mid_exposure_device_micros: mid,
            arrival_nanos: self.depth.info.timestamp_nanos,
            exposure_micros: self.depth.exposure_micros,
        })
    }

    /// The next pair, lent: the two driver buffers leave their rings until
    /// [`D415Camera::give_back`] (the pipeline reads them where the camera wrote them).
    pub fn next_lent(&mut self) -> Result<LentFrame, CameraError> {
        let meta = self.pair()?;
        let (Some(depth), Some(ir)) = (self.depth.video.detach(), self.ir.video.detach()) else {
            return Err(self.bad("no buffer to lend".into()));
        };
        Ok(LentFrame {
            meta,
            depth_units_mm: self.depth_units_mm,
            depth,
            ir,
        })
    }

    /// Gives a lent pair's buffers back to the driver.
    pub fn give_back(&mut self, frame: LentFrame) -> Result<(), CameraError> {
        self.depth.video.requeue(frame.depth)?;
        self.ir.video.requeue(frame.ir)
    }
}

/// A D4XX metadata buffer with the capture-timing block (tests and replays): 12-byte
/// uvcvideo header, 12-byte UVC header with `pts_micros`, the block with `frame_counter`,
/// `sensor_timestamp_micros` and a 500 us exposure.
pub fn d4xx_buffer(frame_counter: u32, pts_micros: u32, sensor_timestamp_micros: u32) -> Vec<u8> {
    let mut b = vec![0u8; 12];
    b.extend_from_slice(&[12, 0]);
    b.extend_from_slice(&pts_micros.to_le_bytes());
    b.extend_from_slice(&[0; 6]);
    let mut block = vec![0u8; 40];
    block[0..4].copy_from_slice(&democap_core::d415::CAPTURE_TIMING_BLOCK.to_le_bytes());
    block[4..8].copy_from_slice(&40u32.to_le_bytes());
    block[16..20].copy_from_slice(&frame_counter.to_le_bytes());
    block[20..24].copy_from_slice(&sensor_timestamp_micros.to_le_bytes());
    block[28..32].copy_from_slice(&500u32.to_le_bytes());
    b.extend_from_slice(&block);
    b
}

/// A D415 over scripted streams (tests, replays): `frames` pairs of depth and IR with
/// metadata, frame counters from `first_counter`, 11 ms apart; IR pixels hold the counter's
/// low byte, depth pixels 1000 + the counter. `pace`: how long each depth frame takes to
/// arrive (none: as fast as they are asked for).
pub fn scripted_camera(
    id: u8,
    intrinsics: Intrinsics,
    first_counter: u32,
    frames: u32,
    pace: Option<Duration>,
) -> D415Camera<FakeStream> {
    let mut streams = [(); 4].map(|_| FakeStream::default());
    streams[0].pace = pace;
    let pixels = intrinsics.size.pixel_count();
    for k in 0..frames {
        let fc = first_counter + k;
        let px: Vec<u8> = (0..pixels)
            .flat_map(|_| (1000u16.wrapping_add(fc as u16)).to_le_bytes())
            .collect();
        let t = u64::from(k) * 11_000_000;
        streams[0].push(k, t, &px);
        streams[1].push(k, 0, &d4xx_buffer(fc, 1_000_000 + fc * 11_111, 3_000));
        streams[2].push(k, t, &vec![fc as u8; pixels]);
        streams[3].push(k, 0, &d4xx_buffer(fc, 1_000_000 + fc * 11_111, 3_000));
    }
    let [d, dm, i, im] = streams;
    D415Camera::new(
        id,
        intrinsics,
        1.0,
        (d, Some(dm)),
        (i, Some(im)),
        Duration::from_millis(5),
    )
}

/// The formats a node offers, as its capabilities and FourCCs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeInfo {
    pub path: PathBuf,
    pub device_caps: u32,
    pub formats: Vec<[u8; 4]>,
}

/// A D415's depth-function nodes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct D415Nodes {
    pub depth: PathBuf,
    pub depth_meta: Option<PathBuf>,
    pub ir: PathBuf,
    pub ir_meta: Option<PathBuf>,
}

fn node_number(p: &Path) -> Option<u32> {
    p.file_name()?.to_str()?.strip_prefix("video")?.parse().ok()
}

/// Tells the depth node (offers `Z16 `) from the IR node (offers `GREY`), and gives each the
/// metadata node uvcvideo registered right after it. Names what is missing otherwise.
pub fn classify(nodes: &[NodeInfo]) -> Result<D415Nodes, String> {
    let mut sorted: Vec<&NodeInfo> = nodes.iter().collect();
    sorted.sort_by_key(|n| node_number(&n.path).unwrap_or(u32::MAX));
    let video = |fourcc: &[u8; 4], not: Option<&[u8; 4]>| {
        sorted.iter().copied().find(|n| {
            n.device_caps & kernel::CAP_VIDEO_CAPTURE != 0
                && n.formats.contains(fourcc)
                && not.is_none_or(|x| !n.formats.contains(x))
        })
    };
    let meta_after = |v: &NodeInfo| {
        let number = node_number(&v.path)?;
        sorted
            .iter()
            .find(|n| {
                n.device_caps & kernel::CAP_META_CAPTURE != 0
                    && node_number(&n.path) == Some(number + 1)
            })
            .map(|n| n.path.clone())
    };
    let listed = || {
        nodes
            .iter()
            .map(|n| {
                format!(
                    "{} [{}]",
                    n.path.display(),
                    n.formats
                        .iter()
                        .map(|f| String::from_utf8_lossy(f).trim().to_string())
                        .collect::<Vec<_>>()
                        .join(",")
                )
            })
            .collect::<Vec<_>>()
            .join(" ")
    };
    let depth = video(b"Z16 ", None)
        .ok_or_else(|| format!("no node offers Z16 depth among: {}", listed()))?;
    let ir = video(b"GREY", Some(b"Z16 "))
        .ok_or_else(|| format!("no node offers GREY infrared among: {}", listed()))?;
    Ok(D415Nodes {
        depth: depth.path.clone(),
        depth_meta: meta_after(depth),
        ir: ir.path.clone(),
        ir_meta: meta_after(ir),
    })
}

/// Reads a node's capabilities and video formats from the kernel.
pub fn probe_node(path: &Path) -> Result<NodeInfo, CameraError> {
    let device =
        v4l::Device::with_path(path).map_err(|e| CameraError::from_io("open", path, &e))?;
    let caps = kernel::query_caps(device.handle().fd())
        .map_err(|e| CameraError::from_io("query capabilities", path, &e))?;
    let formats = if caps.device_caps & kernel::CAP_VIDEO_CAPTURE != 0 {
        device
            .enum_formats()
            .map_err(|e| CameraError::from_io("list formats", path, &e))?
            .iter()
            .map(|f| f.fourcc.repr)
            .collect()
    } else {
        Vec::new()
    };
    Ok(NodeInfo {
        path: path.to_path_buf(),
        device_caps: caps.device_caps,
        formats,
    })
}

/// The depth function's controls that marker capture needs, through the depth extension
/// unit (unit 3) and the standard gain control.
pub mod controls {
    use std::io;
    use std::os::raw::c_int;

    use crate::kernel::{self, uvc_query};

    /// The depth extension unit.
    pub const DEPTH_XU: u8 = 3;
    pub const EMITTER: u8 = 2;
    pub const EXPOSURE: u8 = 3;
    pub const LASER_POWER: u8 = 4;
    pub const AUTO_EXPOSURE: u8 = 0x0B;
    /// `V4L2_CID_GAIN`.
    pub const CID_GAIN: u32 = 0x0098_0913;

    /// What the markers need: auto exposure off, a short manual exposure, the laser on at a
    /// set power, a gain.
    #[derive(Clone, Copy, Debug, PartialEq, Eq)]
    pub struct MarkerSettings {
        pub exposure_micros: u32,
        pub laser_power_mw: u16,
        pub gain: i32,
    }

    /// Applies `s` on the depth node `fd`, naming the control that failed.
    pub fn apply(fd: c_int, s: &MarkerSettings) -> Result<(), String> {
        let xu = |selector: u8, data: &mut [u8], name: &str| {
            kernel::xu_query(fd, DEPTH_XU, selector, uvc_query::SET_CUR, data)
                .map_err(|e: io::Error| format!("{name}: {e}"))
        };
        xu(AUTO_EXPOSURE, &mut [0u8], "auto exposure off")?;
        xu(EXPOSURE, &mut s.exposure_micros.to_le_bytes(), "exposure")?;
        xu(EMITTER, &mut [1u8], "emitter (laser on)")?;
        xu(
            LASER_POWER,
            &mut s.laser_power_mw.to_le_bytes(),
            "laser power",
        )?;
        kernel::set_control(fd, CID_GAIN, s.gain).map_err(|e| format!("gain: {e}"))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::panic)]
    use super::*;
    use democap_core::frame::FrameSize;

    const W: u16 = 4;
    const H: u16 = 2;

    fn d4xx(frame_counter: u32, pts: u32, sensor_ts: u32) -> Vec<u8> {
        d4xx_buffer(frame_counter, pts, sensor_ts)
    }

    fn intrinsics() -> Intrinsics {
        Intrinsics {
            size: FrameSize::new(W, H).unwrap(),
            fx: 2.0,
            fy: 2.0,
            ppx: 1.5,
            ppy: 0.5,
        }
    }

    /// Depth stream with sequences `seqs` and frame counters `fc`; IR likewise.
    fn camera(depth: &[(u32, u32)], ir: &[(u32, u32)]) -> D415Camera<FakeStream> {
        let mut streams = [(); 4].map(|_| FakeStream::default());
        for &(seq, fc) in depth {
            let px: Vec<u8> = (0..W * H)
                .flat_map(|i| (1000 + i + fc as u16).to_le_bytes())
                .collect();
            streams[0].push(seq, seq as u64 * 11_000_000, &px);
            streams[1].push(seq, 0, &d4xx(fc, 1_000_000 + fc * 11_111, 3_000));
        }
        for &(seq, fc) in ir {
            streams[2].push(
                seq,
                seq as u64 * 11_000_000,
                &vec![fc as u8; (W * H) as usize],
            );
            streams[3].push(seq, 0, &d4xx(fc, 1_000_000 + fc * 11_111, 3_000));
        }
        let [d, dm, i, im] = streams;
        D415Camera::new(
            2,
            intrinsics(),
            1.0,
            (d, Some(dm)),
            (i, Some(im)),
            Duration::ZERO,
        )
    }

    #[test]
    fn depth_and_ir_pair_by_frame_counter_and_drops_are_counted() {
        // Depth starts at counter 100, IR one frame later; depth drops sequence 3 (counter
        // 103) in the driver.
        let mut cam = camera(
            &[(0, 100), (1, 101), (2, 102), (4, 104)],
            &[(0, 101), (1, 102), (2, 103), (3, 104)],
        );
        let f = cam.next_frame().unwrap();
        assert_eq!(f.meta.frame_counter, 101);
        assert_eq!(f.ir.pixels()[0], 101);
        assert_eq!(f.depth.pixels()[0], 1000 + 101);
        assert_eq!(f.meta.camera_id, 2);
        // Mid-exposure = PTS - sensor timestamp, device microseconds.
        assert_eq!(
            f.meta.mid_exposure_device_micros,
            1_000_000 + 101 * 11_111 - 3_000
        );
        assert_eq!(f.meta.exposure_micros, 500);
        assert_eq!(f.meta.arrival_nanos, 11_000_000);
        assert_eq!(cam.next_frame().unwrap().meta.frame_counter, 102);
        // Depth 104 pairs with IR 104; IR 103 has no depth partner.
        assert_eq!(cam.next_frame().unwrap().meta.frame_counter, 104);
        let c = cam.counters;
        assert_eq!(c.driver_drops, 1);
        assert_eq!(c.unpaired, 2);
        assert_eq!(c.delivered, 3);
        assert_eq!(c.metadata_missing, 0);
    }

    #[test]
    fn lent_frames_stay_out_of_the_ring_until_given_back() {
        let mut cam = camera(&[(0, 5), (1, 6)], &[(0, 5), (1, 6)]);
        let a = cam.next_lent().unwrap();
        let b = cam.next_lent().unwrap();
        // Both held at once, each its own frame: nothing was overwritten or copied back.
        assert_eq!((a.meta.frame_counter, b.meta.frame_counter), (5, 6));
        assert_eq!(a.ir()[0], 5);
        assert_eq!(b.ir()[0], 6);
        assert_eq!(a.depth()[0], 1000 + 5);
        assert_eq!(cam.depth.video.lent, 2);
        cam.give_back(a).unwrap();
        cam.give_back(b).unwrap();
        assert_eq!((cam.depth.video.returned, cam.ir.video.returned), (2, 2));
        assert_eq!(cam.depth.video.lent, 0);
    }

    #[test]
    fn a_vanished_node_is_a_disconnection() {
        let mut cam = camera(&[(0, 7)], &[(0, 7)]);
        assert!(cam.next_frame().is_ok());
        let e = CameraError::from_io(
            "dequeue",
            Path::new("/dev/video4"),
            &io::Error::from_raw_os_error(libc::ENODEV),
        );
        assert!(e.message.contains("/dev/video4: dequeue"), "{e}");
        assert!(e.message.contains("unplugged"), "{e}");
        cam.depth.video.push_error(e);
        let err = cam.next_frame().unwrap_err();
        assert_eq!(ports::Error::kind(&err), ErrorKind::Disconnected);
        // Nothing more: a timeout, not a panic.
        let err = cam.next_frame().unwrap_err();
        assert_eq!(ports::Error::kind(&err), ErrorKind::Timeout);
    }

    #[test]
    fn short_damaged_and_unmetered_frames_are_named_or_counted() {
        // A short depth buffer.
        let mut cam = camera(&[], &[(0, 1)]);
        cam.depth.video.push(0, 0, &[0; 6]);
        cam.depth.meta.as_mut().unwrap().push(0, 0, &d4xx(1, 0, 0));
        let e = cam.next_frame().unwrap_err();
        assert_eq!(ports::Error::kind(&e), ErrorKind::BadFrame);
        assert!(
            e.message.contains("short frame: depth 6 of 16 bytes"),
            "{e}"
        );

        // A damaged buffer is skipped; a frame without metadata takes its buffer's time.
        let mut cam = camera(&[], &[(1, 1)]);
        let px = vec![0u8; (W * H * 2) as usize];
        cam.depth.video.push(0, 0, &px);
        cam.depth
            .video
            .script
            .back_mut()
            .unwrap()
            .as_mut()
            .unwrap()
            .0
            .damaged = true;
        cam.depth.video.push(1, 42_000_000, &px);
        // Metadata of sequence 1 is missing: the next metadata buffer is of sequence 2.
        cam.depth.meta.as_mut().unwrap().push(2, 0, &d4xx(9, 0, 0));
        // Without a frame counter the pair falls back to the sequence, which IR shares here.
        cam.ir.meta = None;
        let f = cam.next_frame().unwrap();
        assert_eq!(f.meta.arrival_nanos, 42_000_000);
        assert_eq!(f.meta.mid_exposure_device_micros, 42_000);
        assert_eq!(cam.counters.damaged, 1);
        assert_eq!(cam.counters.metadata_missing, 2);
    }

    #[test]
    fn the_device_clock_is_unwrapped_past_32_bits() {
        let mut u = Unwrap32::default();
        assert_eq!(u.extend(u32::MAX - 10), u64::from(u32::MAX - 10));
        assert_eq!(u.extend(5), (1u64 << 32) + 5);
        // A small step back (reordering) is not a wrap.
        assert_eq!(u.extend(3), (1u64 << 32) + 3);
    }

    fn node(n: u32, caps: u32, formats: &[&[u8; 4]]) -> NodeInfo {
        NodeInfo {
            path: PathBuf::from(format!("/dev/video{n}")),
            device_caps: caps,
            formats: formats.iter().map(|f| **f).collect(),
        }
    }

    #[test]
    fn nodes_are_told_apart_by_their_formats() {
        let v = kernel::CAP_VIDEO_CAPTURE | kernel::CAP_STREAMING;
        let m = kernel::CAP_META_CAPTURE | kernel::CAP_STREAMING;
        // The order uvcvideo registers them in: depth, its metadata, IR, its metadata.
        let nodes = [
            node(12, m, &[]),
            node(11, v, &[b"GREY", b"Y8I ", b"Y16 "]),
            node(10, m, &[]),
            node(9, v, &[b"Z16 "]),
        ];
        let found = classify(&nodes).unwrap();
        assert_eq!(found.depth, PathBuf::from("/dev/video9"));
        assert_eq!(found.depth_meta, Some(PathBuf::from("/dev/video10")));
        assert_eq!(found.ir, PathBuf::from("/dev/video11"));
        assert_eq!(found.ir_meta, Some(PathBuf::from("/dev/video12")));
        // Without metadata nodes (an old kernel) the video nodes are still found.
        let found = classify(
            &nodes[1..2]
                .iter()
                .chain(&nodes[3..])
                .cloned()
                .collect::<Vec<_>>(),
        )
        .unwrap();
        assert_eq!(found.depth_meta, None);
        let e = classify(&nodes[..3]).unwrap_err();
        assert!(e.contains("no node offers Z16 depth"), "{e}");
        assert!(e.contains("/dev/video11 [GREY,Y8I,Y16]"), "{e}");
    }
}
