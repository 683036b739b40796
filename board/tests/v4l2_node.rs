//! democap's own V4L2 path (node probing, mmap streaming, metadata format, the extension-unit
//! transport's errors) against a real kernel node. Ignored where no node is named: set
//! `DEMOCAP_V4L2_NODE` to a video capture node offering `GREY` (the boot test loads the
//! kernel's `vivid` driver in its emulated arm64 guest and runs these there), and
//! `DEMOCAP_V4L2_META_NODE` to its metadata capture node when there is one.
//!
//! What this exercises for real: VIDIOC_QUERYCAP/ENUM_FMT/S_FMT/S_PARM, REQBUFS, QUERYBUF,
//! mmap, QBUF/DQBUF with poll, STREAMON/OFF, sequence numbers and timestamps, META_CAPTURE
//! S_FMT, UVCIOC_CTRL_QUERY. What it cannot: a D415's Z16 and D4XX formats, its extension
//! unit's answers, USB unplug.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::PathBuf;
use std::time::Duration;

use democap_board::d415::{Hwm, XuTransport};
use democap_board::v4l2::{FrameStream, V4l2Stream, probe_node};

fn node(var: &str) -> Option<PathBuf> {
    std::env::var_os(var).map(PathBuf::from)
}

#[test]
#[ignore = "needs a V4L2 capture node (DEMOCAP_V4L2_NODE), e.g. vivid in the boot test"]
fn a_kernel_node_streams_grey_by_mmap_with_sequences_and_times() {
    let path = node("DEMOCAP_V4L2_NODE").expect("DEMOCAP_V4L2_NODE");
    let info = probe_node(&path).unwrap();
    assert!(
        info.formats.contains(b"GREY"),
        "{} offers {:?}",
        path.display(),
        info.formats
    );
    let mut s = V4l2Stream::video(&path, *b"GREY", 640, 480, 30, 4).unwrap();
    assert!(s.buffers() >= 2);
    let mut last: Option<(u32, u64)> = None;
    let mut drops = 0u32;
    for _ in 0..30 {
        let b = s.advance(Duration::from_secs(5)).unwrap();
        assert_eq!(s.bytes().len(), 640 * 480, "cut to bytesused");
        assert!(!b.damaged);
        if let Some((seq, t)) = last {
            assert!(b.sequence > seq, "sequence {} after {seq}", b.sequence);
            drops += b.sequence - seq - 1;
            assert!(b.timestamp_nanos > t, "timestamps increase");
        }
        last = Some((b.sequence, b.timestamp_nanos));
    }
    // Under emulation the driver may skip a few frames; most arrive.
    assert!(drops < 15, "{drops} frames dropped of 30");
    s.stop().unwrap();
    // While its buffers exist the node's format cannot change: the kernel says busy, and
    // the error says so.
    let e = V4l2Stream::video(&path, *b"GREY", 640, 360, 30, 4).unwrap_err();
    assert!(e.message.contains("another program streams from it"), "{e}");
    drop(s);
    // A mode the node does not have is refused by name.
    let e = V4l2Stream::video(&path, *b"Z16 ", 848, 480, 90, 4).unwrap_err();
    assert!(e.message.contains("asked for Z16  848x480"), "{e}");
    eprintln!(
        "{}: 30 frames, {drops} dropped by the driver; {} formats offered, GREY among them",
        path.display(),
        info.formats.len()
    );
}

#[test]
#[ignore = "needs a V4L2 capture node (DEMOCAP_V4L2_NODE), e.g. vivid in the boot test"]
fn integer_controls_are_set_and_read_back_with_the_raw_ioctl() {
    use democap_board::kernel::{get_control, set_control};
    use democap_board::v4l2::controls::CID_GAIN;
    use std::os::fd::AsRawFd;
    const CID_AUTOGAIN: u32 = 0x0098_0912;
    let path = node("DEMOCAP_V4L2_NODE").expect("DEMOCAP_V4L2_NODE");
    let f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&path)
        .unwrap();
    let fd = f.as_raw_fd();
    // Manual gain, as the markers need it (vivid has the standard gain controls).
    set_control(fd, CID_AUTOGAIN, 0).unwrap();
    for gain in [42, 7] {
        set_control(fd, CID_GAIN, gain).unwrap();
        assert_eq!(get_control(fd, CID_GAIN).unwrap(), gain);
    }
    // A control the node does not have is the kernel's error, not a silent success.
    assert!(set_control(fd, 0x0098_09ff, 1).is_err());
}

#[test]
#[ignore = "needs a V4L2 capture node (DEMOCAP_V4L2_NODE), e.g. vivid in the boot test"]
fn hardware_monitor_over_a_node_without_the_extension_unit_says_so() {
    let path = node("DEMOCAP_V4L2_NODE").expect("DEMOCAP_V4L2_NODE");
    let mut hwm = Hwm::new(XuTransport::open(&path).unwrap());
    let e = hwm.device_info().unwrap_err().to_string();
    assert!(e.contains("not a D415 depth node"), "{e}");
    assert!(e.contains(&path.display().to_string()), "{e}");
}

#[test]
#[ignore = "needs a V4L2 metadata node (DEMOCAP_V4L2_META_NODE), e.g. vivid in the boot test"]
fn a_metadata_node_refuses_d4xx_by_name_and_keeps_step_with_its_video() {
    let video = node("DEMOCAP_V4L2_NODE").expect("DEMOCAP_V4L2_NODE");
    let meta = node("DEMOCAP_V4L2_META_NODE").expect("DEMOCAP_V4L2_META_NODE");
    // vivid's metadata node emulates uvcvideo's default format (UVCH, the standard payload
    // header only), as a D415 on a kernel without D4XX support would: the refusal names the
    // fix.
    let e = V4l2Stream::meta(&meta, *b"D4XX", 4).unwrap_err();
    assert!(
        e.message.contains("D4XX") && e.message.contains("got UVCH"),
        "{e}"
    );
    let mut m = V4l2Stream::meta(&meta, *b"UVCH", 4).unwrap();
    let mut v = V4l2Stream::video(&video, *b"GREY", 640, 480, 30, 4).unwrap();
    // uvcvideo gives a frame's video and metadata buffers the same sequence; vivid counts
    // each stream from its own start, so here the two keep a constant offset instead. Either
    // way, pairing by sequence needs the metadata to keep step with the video.
    let mut offsets = Vec::new();
    for _ in 0..10 {
        let vb = v.advance(Duration::from_secs(5)).unwrap();
        let mb = m.advance(Duration::from_secs(5)).unwrap();
        assert!(!m.bytes().is_empty());
        offsets.push(i64::from(vb.sequence) - i64::from(mb.sequence));
    }
    let same = offsets.iter().filter(|o| **o == offsets[9]).count();
    assert!(same >= 5, "video - metadata sequence offsets {offsets:?}");
    v.stop().unwrap();
    m.stop().unwrap();
}
