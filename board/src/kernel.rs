//! The few raw kernel calls the v4l crate does not make safely for us, each behind a safe
//! function: V4L2 mmap streaming (own buffer ring, so a dequeued buffer can be lent for as
//! long as the caller needs it and stopping never panics, unlike v4l 0.14's `MmapStream`),
//! `VIDIOC_QUERYCAP`'s per-node `device_caps`, the metadata node's format (`D4XX`),
//! integer controls (`VIDIOC_S_CTRL`/`G_CTRL`, which v4l 0.14.0 sends with a wrong size) and
//! the UVC extension-unit query (`UVCIOC_CTRL_QUERY`).
//!
//! This is the one module of the board crate with `unsafe`: every block is an `ioctl`,
//! `mmap`/`munmap` or a slice over a mapping this module owns, with its argument built here.
#![allow(unsafe_code)]

use std::io;
use std::os::raw::{c_int, c_void};
use std::sync::Arc;
use std::time::Duration;

use v4l::device::Handle;
use v4l::v4l_sys::{
    timeval, v4l2_buffer, v4l2_capability, v4l2_control, v4l2_format, v4l2_requestbuffers,
};
use v4l::v4l2::vidioc;

/// `V4L2_MEMORY_MMAP`.
const MEMORY_MMAP: u32 = 1;
/// `V4L2_BUF_FLAG_ERROR`: the driver filled the buffer but its data is damaged.
const BUF_FLAG_ERROR: u32 = 0x40;
/// `V4L2_CAP_DEVICE_CAPS`: `device_caps` is valid.
const CAP_DEVICE_CAPS: u32 = 0x8000_0000;

fn ioctl<T>(fd: c_int, request: vidioc::_IOC_TYPE, arg: &mut T) -> io::Result<()> {
    // SAFETY: `arg` is a live, exclusively borrowed value of the type the request is declared
    // with (each caller pairs the request with its struct), so the kernel reads and writes
    // within it.
    unsafe { v4l::v4l2::ioctl(fd, request, (arg as *mut T).cast::<c_void>()) }
}

/// The errors a vanished device (unplugged, its node removed) gives on its open file.
pub fn is_unplugged(e: &io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc::ENODEV | libc::ENXIO | libc::ESHUTDOWN)
    )
}

fn zeroed<T: Copy>() -> T {
    // SAFETY: only used for the kernel's plain-old-data structs (integers, arrays, unions of
    // those, null pointers), for which all-zero is the documented initial value.
    unsafe { std::mem::zeroed() }
}

/// What a node is for, from `VIDIOC_QUERYCAP`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NodeCaps {
    /// The node's own capabilities (`device_caps`; the device's when the driver has none).
    pub device_caps: u32,
}

/// `V4L2_CAP_VIDEO_CAPTURE`.
pub const CAP_VIDEO_CAPTURE: u32 = 0x0000_0001;
/// `V4L2_CAP_META_CAPTURE`.
pub const CAP_META_CAPTURE: u32 = 0x0080_0000;
/// `V4L2_CAP_STREAMING`.
pub const CAP_STREAMING: u32 = 0x0400_0000;

pub fn query_caps(fd: c_int) -> io::Result<NodeCaps> {
    let mut cap: v4l2_capability = zeroed();
    ioctl(fd, vidioc::VIDIOC_QUERYCAP, &mut cap)?;
    Ok(NodeCaps {
        device_caps: if cap.capabilities & CAP_DEVICE_CAPS != 0 {
            cap.device_caps
        } else {
            cap.capabilities
        },
    })
}

/// Sets a metadata capture node's format (`V4L2_BUF_TYPE_META_CAPTURE`), returns the
/// format and buffer size the driver chose.
pub fn set_meta_format(fd: c_int, fourcc: [u8; 4]) -> io::Result<([u8; 4], u32)> {
    let mut f: v4l2_format = zeroed();
    f.type_ = BUF_TYPE_META_CAPTURE;
    f.fmt.meta.dataformat = u32::from_le_bytes(fourcc);
    ioctl(fd, vidioc::VIDIOC_S_FMT, &mut f)?;
    // SAFETY: the union's `meta` member is the one the kernel fills for this buffer type.
    let meta = unsafe { f.fmt.meta };
    Ok((meta.dataformat.to_le_bytes(), meta.buffersize))
}

/// `V4L2_BUF_TYPE_VIDEO_CAPTURE`.
pub const BUF_TYPE_VIDEO_CAPTURE: u32 = 1;
/// `V4L2_BUF_TYPE_META_CAPTURE`.
pub const BUF_TYPE_META_CAPTURE: u32 = 13;

/// Sets an integer control (the right size, unlike v4l 0.14.0's `set_control`).
pub fn set_control(fd: c_int, id: u32, value: i32) -> io::Result<()> {
    let mut c = v4l2_control { id, value };
    ioctl(fd, vidioc::VIDIOC_S_CTRL, &mut c)
}

pub fn get_control(fd: c_int, id: u32) -> io::Result<i32> {
    let mut c = v4l2_control { id, value: 0 };
    ioctl(fd, vidioc::VIDIOC_G_CTRL, &mut c)?;
    Ok(c.value)
}

/// `struct uvc_xu_control_query` (linux/uvcvideo.h).
#[repr(C)]
struct UvcXuControlQuery {
    unit: u8,
    selector: u8,
    query: u8,
    size: u16,
    data: *mut u8,
}

/// `_IOWR('u', 0x21, struct uvc_xu_control_query)`.
const UVCIOC_CTRL_QUERY: vidioc::_IOC_TYPE = ((3 << 30)
    | ((std::mem::size_of::<UvcXuControlQuery>() as u32) << 16)
    | ((b'u' as u32) << 8)
    | 0x21) as vidioc::_IOC_TYPE;

/// UVC request codes for [`xu_query`].
pub mod uvc_query {
    pub const SET_CUR: u8 = 0x01;
    pub const GET_CUR: u8 = 0x81;
    pub const GET_MIN: u8 = 0x82;
    pub const GET_MAX: u8 = 0x83;
    pub const GET_LEN: u8 = 0x85;
}

/// One UVC extension-unit request on a uvcvideo node: `data` is sent (SET_CUR) or filled
/// (GET_*), its whole length.
pub fn xu_query(fd: c_int, unit: u8, selector: u8, query: u8, data: &mut [u8]) -> io::Result<()> {
    let size = u16::try_from(data.len())
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "UVC XU data over 64 KiB"))?;
    let mut q = UvcXuControlQuery {
        unit,
        selector,
        query,
        size,
        data: data.as_mut_ptr(),
    };
    ioctl(fd, UVCIOC_CTRL_QUERY, &mut q)
}

/// One dequeued buffer's description.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BufInfo {
    /// The driver's buffer index.
    pub index: u32,
    pub bytes_used: u32,
    /// The stream's sequence number (counts every frame the driver saw, so gaps are drops).
    pub sequence: u32,
    /// The buffer's timestamp, CLOCK_MONOTONIC nanoseconds (uvcvideo: start of frame).
    pub timestamp_nanos: u64,
    /// The driver flagged the data as damaged.
    pub damaged: bool,
}

fn timeval_nanos(t: timeval) -> u64 {
    (t.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(t.tv_usec as u64 * 1000)
}

struct Mapping {
    ptr: *mut c_void,
    len: usize,
}

/// A stream's buffer mappings, shared with the leases of its buffers: unmapped when the
/// stream and every lease are gone, so a lease never reads unmapped memory.
struct Mappings(Vec<Mapping>);

// SAFETY: plain memory mapped by this process; the mappings are only read through
// `Lease::bytes` while the buffer is dequeued (the driver does not write it), and through
// `MmapStream::bytes`, so sharing them between the camera and capture threads is sound.
unsafe impl Send for Mappings {}
// SAFETY: as above: readers only, of buffers the driver has handed over.
unsafe impl Sync for Mappings {}

impl Drop for Mappings {
    fn drop(&mut self) {
        for m in self.0.drain(..) {
            // SAFETY: each mapping was made in `MmapStream::new` with this pointer and
            // length and is unmapped once, here, when nothing refers to it any more.
            unsafe {
                libc::munmap(m.ptr, m.len);
            }
        }
    }
}

/// One dequeued buffer taken out of the stream's ring (see [`MmapStream::detach`]): readable
/// for as long as it is held, and given back with [`MmapStream::requeue`].
pub struct Lease {
    maps: Arc<Mappings>,
    info: BufInfo,
}

impl std::fmt::Debug for Lease {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Lease").field("info", &self.info).finish()
    }
}

impl Lease {
    pub fn info(&self) -> BufInfo {
        self.info
    }

    /// The buffer's bytes, cut to what the driver filled.
    pub fn bytes(&self) -> &[u8] {
        match self.maps.0.get(self.info.index as usize) {
            // SAFETY: the mapping lives as long as `self.maps`; the buffer was dequeued and
            // is not queued again before this lease is consumed by `requeue` (which ends
            // every borrow of it), so the driver does not write it meanwhile. After the
            // stream stopped the memory stays mapped and holds the last frame.
            Some(m) => unsafe {
                std::slice::from_raw_parts(
                    m.ptr.cast::<u8>(),
                    (self.info.bytes_used as usize).min(m.len),
                )
            },
            None => &[],
        }
    }
}

/// A V4L2 mmap capture stream with its own buffer ring. One buffer at a time is held by the
/// caller (the last one [`MmapStream::dequeue`] returned, readable with [`MmapStream::bytes`]);
/// it goes back to the driver on the next `dequeue`, unless it was [detached](Self::detach)
/// as a [`Lease`] to be given back later.
pub struct MmapStream {
    handle: Arc<Handle>,
    buf_type: u32,
    maps: Arc<Mappings>,
    held: Option<BufInfo>,
    streaming: bool,
}

impl std::fmt::Debug for MmapStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MmapStream")
            .field("fd", &self.handle.fd())
            .field("buf_type", &self.buf_type)
            .field("buffers", &self.maps.0.len())
            .field("streaming", &self.streaming)
            .finish()
    }
}

impl MmapStream {
    /// Requests `count` driver buffers of `buf_type` and maps them. The driver may grant
    /// more; fewer than 2 is refused.
    pub fn new(handle: Arc<Handle>, buf_type: u32, count: u32) -> io::Result<Self> {
        let fd = handle.fd();
        let mut req: v4l2_requestbuffers = zeroed();
        req.count = count;
        req.type_ = buf_type;
        req.memory = MEMORY_MMAP;
        ioctl(fd, vidioc::VIDIOC_REQBUFS, &mut req)?;
        if req.count < 2 {
            return Err(io::Error::other(format!(
                "the driver granted {} buffers, 2 at least are needed",
                req.count
            )));
        }
        let mut maps = Mappings(Vec::with_capacity(req.count as usize));
        for index in 0..req.count {
            let mut b: v4l2_buffer = zeroed();
            b.index = index;
            b.type_ = buf_type;
            b.memory = MEMORY_MMAP;
            ioctl(fd, vidioc::VIDIOC_QUERYBUF, &mut b)?;
            // SAFETY: for an MMAP buffer the kernel fills `m.offset`.
            let offset = unsafe { b.m.offset };
            // SAFETY: maps the driver's buffer `index` at the offset and length the driver
            // reported; `Mappings` unmaps it exactly once.
            let ptr = unsafe {
                libc::mmap(
                    std::ptr::null_mut(),
                    b.length as usize,
                    libc::PROT_READ | libc::PROT_WRITE,
                    libc::MAP_SHARED,
                    fd,
                    offset as libc::off_t,
                )
            };
            if ptr == libc::MAP_FAILED {
                return Err(io::Error::last_os_error());
            }
            maps.0.push(Mapping {
                ptr,
                len: b.length as usize,
            });
        }
        Ok(Self {
            handle,
            buf_type,
            maps: Arc::new(maps),
            held: None,
            streaming: false,
        })
    }

    pub fn buffers(&self) -> usize {
        self.maps.0.len()
    }

    fn queue(&mut self, index: u32) -> io::Result<()> {
        let mut b: v4l2_buffer = zeroed();
        b.index = index;
        b.type_ = self.buf_type;
        b.memory = MEMORY_MMAP;
        ioctl(self.handle.fd(), vidioc::VIDIOC_QBUF, &mut b)
    }

    /// Queues every buffer and starts streaming.
    pub fn start(&mut self) -> io::Result<()> {
        for index in 0..self.maps.0.len() as u32 {
            self.queue(index)?;
        }
        let mut t = self.buf_type as c_int;
        ioctl(self.handle.fd(), vidioc::VIDIOC_STREAMON, &mut t)?;
        self.streaming = true;
        Ok(())
    }

    /// Gives the held buffer back to the driver and waits up to `timeout` for the next.
    pub fn dequeue(&mut self, timeout: Duration) -> io::Result<BufInfo> {
        if let Some(held) = self.held.take() {
            self.queue(held.index)?;
        }
        let ready = self.handle.poll(
            libc::POLLIN,
            timeout.as_millis().min(i32::MAX as u128) as i32,
        )?;
        if ready == 0 {
            return Err(io::Error::new(io::ErrorKind::TimedOut, "no buffer in time"));
        }
        let mut b: v4l2_buffer = zeroed();
        b.type_ = self.buf_type;
        b.memory = MEMORY_MMAP;
        ioctl(self.handle.fd(), vidioc::VIDIOC_DQBUF, &mut b)?;
        let len = self.maps.0.get(b.index as usize).map_or(0, |m| m.len);
        let info = BufInfo {
            index: b.index,
            bytes_used: b.bytesused.min(len as u32),
            sequence: b.sequence,
            timestamp_nanos: timeval_nanos(b.timestamp),
            damaged: b.flags & BUF_FLAG_ERROR != 0,
        };
        self.held = Some(info);
        Ok(info)
    }

    /// The held buffer, cut to the bytes the driver filled (empty when none is held).
    pub fn bytes(&self) -> &[u8] {
        match self
            .held
            .and_then(|h| self.maps.0.get(h.index as usize).map(|m| (h, m)))
        {
            // SAFETY: the mapping is live as long as `self.maps`, at least `len` long, and
            // the buffer is dequeued (the driver does not write it) until the next `dequeue`,
            // which needs `&mut self` and so ends this borrow first.
            Some((h, m)) => unsafe {
                std::slice::from_raw_parts(m.ptr.cast::<u8>(), h.bytes_used as usize)
            },
            None => &[],
        }
    }

    /// Takes the held buffer out of the ring: the next `dequeue` does not queue it again;
    /// [`MmapStream::requeue`] does, when its user is done with it.
    pub fn detach(&mut self) -> Option<Lease> {
        self.held.take().map(|info| Lease {
            maps: self.maps.clone(),
            info,
        })
    }

    /// Gives a leased buffer back to the driver. A lease of another stream (one that was
    /// stopped and opened again since) is only dropped.
    pub fn requeue(&mut self, lease: Lease) -> io::Result<()> {
        if Arc::ptr_eq(&lease.maps, &self.maps) && self.streaming {
            self.queue(lease.info.index)
        } else {
            Ok(())
        }
    }

    /// Stops streaming; the buffers return to the driver.
    pub fn stop(&mut self) -> io::Result<()> {
        if self.streaming {
            self.streaming = false;
            self.held = None;
            let mut t = self.buf_type as c_int;
            ioctl(self.handle.fd(), vidioc::VIDIOC_STREAMOFF, &mut t)?;
        }
        Ok(())
    }
}

impl Drop for MmapStream {
    fn drop(&mut self) {
        // A vanished device fails STREAMOFF (ENODEV): nothing more to do for it, and no panic.
        let _ = self.stop();
        // The buffers are freed with the last mapping (vb2 keeps them while mapped): a lease
        // still held by the pipeline stays readable.
        if Arc::strong_count(&self.maps) == 1 {
            let mut req: v4l2_requestbuffers = zeroed();
            req.type_ = self.buf_type;
            req.memory = MEMORY_MMAP;
            // The mappings go first (REQBUFS 0 refuses while buffers are mapped).
            self.maps = Arc::new(Mappings(Vec::new()));
            let _ = ioctl(self.handle.fd(), vidioc::VIDIOC_REQBUFS, &mut req);
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn the_uvc_query_request_has_the_kernels_encoding() {
        // _IOWR('u', 0x21, 16-byte struct) on 64-bit Linux, as uvcvideo.h defines it.
        if std::mem::size_of::<usize>() == 8 {
            // The request type is c_ulong or c_int depending on the target's libc.
            #[allow(clippy::unnecessary_cast)]
            let request = UVCIOC_CTRL_QUERY as u64;
            assert_eq!(request, 0xC010_7521);
        }
    }

    #[test]
    fn calls_on_a_file_that_is_no_video_node_fail_with_the_os_error() {
        let Ok(f) = std::fs::File::open("/dev/null") else {
            return;
        };
        use std::os::fd::AsRawFd;
        // ENOTTY from a kernel; ENOSYS from qemu-user, which passes no ioctl it does not
        // know (the aarch64 cross-test).
        let refused = |e: &io::Error| matches!(e.raw_os_error(), Some(libc::ENOTTY | libc::ENOSYS));
        let e = query_caps(f.as_raw_fd()).map(|_| ()).unwrap_err();
        assert!(refused(&e), "{e}");
        let e = xu_query(f.as_raw_fd(), 3, 1, uvc_query::GET_CUR, &mut [0; 1024]).unwrap_err();
        assert!(refused(&e), "{e}");
    }

    #[test]
    fn timestamps_convert_to_nanoseconds() {
        let t = timeval {
            tv_sec: 12,
            tv_usec: 345_678,
        };
        assert_eq!(timeval_nanos(t), 12_345_678_000);
    }
}
