//! A camera that leaves the bus and comes back: its capture thread marks it lost, the
//! hot-plug thread sees it arrive on its port again, brings it up and sends it down the
//! slot's rejoin channel, and the thread streams again, without a restart. The bus is a fake
//! sysfs (polled), the camera a scripted source; the D415 bring-up itself is tested in the
//! board crate.
#![allow(clippy::unwrap_used, clippy::panic)]

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use democap::capture::{Camera, CameraThreads};
use democap::real::{slots, spawn_rejoin};
use democap_board::usb::BusWatcher;
use democap_core::frame::{DepthFrame, FrameSize, Intrinsics, IrFrame};
use democap_core::ports::{CameraFrame, CameraSource, Error, ErrorKind, FrameMeta};

#[derive(Debug)]
struct Gone;

impl std::fmt::Display for Gone {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("/dev/video9: dequeue: No such device (unplugged)")
    }
}

impl Error for Gone {
    fn kind(&self) -> ErrorKind {
        ErrorKind::Disconnected
    }
}

/// Delivers frames every 5 ms; gone after `frames_left` of them.
struct Scripted {
    frames_left: u64,
    ir: Vec<u8>,
    depth: Vec<u16>,
    n: u32,
}

impl Scripted {
    fn new(frames_left: u64) -> Self {
        Self {
            frames_left,
            ir: vec![0; 8],
            depth: vec![0; 8],
            n: 0,
        }
    }
}

impl CameraSource for Scripted {
    type Error = Gone;
    fn camera_id(&self) -> u8 {
        0
    }
    fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            size: FrameSize::new(4, 2).unwrap(),
            fx: 1.0,
            fy: 1.0,
            ppx: 2.0,
            ppy: 1.0,
        }
    }
    fn next_frame(&mut self) -> Result<CameraFrame<'_>, Gone> {
        std::thread::sleep(Duration::from_millis(5));
        if self.frames_left == 0 {
            return Err(Gone);
        }
        self.frames_left -= 1;
        self.n += 1;
        let size = FrameSize::new(4, 2).unwrap();
        Ok(CameraFrame {
            meta: FrameMeta {
                frame_counter: self.n,
                ..FrameMeta::default()
            },
            ir: IrFrame::new(size, &self.ir).unwrap(),
            depth: DepthFrame::new(size, 1.0, &self.depth).unwrap(),
        })
    }
}

impl Camera for Scripted {}

fn plug(root: &Path, port: &str, serial: &str) {
    let d = root.join("bus/usb/devices").join(port);
    std::fs::create_dir_all(&d).unwrap();
    for (f, v) in [
        ("idVendor", "8086"),
        ("idProduct", "0ad3"),
        ("serial", serial),
        ("speed", "5000"),
    ] {
        std::fs::write(d.join(f), format!("{v}\n")).unwrap();
    }
}

fn wait_for(what: &str, mut ok: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ok() {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn a_camera_that_leaves_and_returns_is_brought_up_again_and_rejoins() {
    let sys = std::env::temp_dir().join(format!("democap-hotplug-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&sys);
    plug(&sys, "2-1", "843112070001");
    let (cams, rejoin) = CameraThreads::start(vec![Scripted::new(20)], &[], u64::MAX).unwrap();
    let counters = cams.counters[0].clone();
    let watcher = BusWatcher::new(&sys, Duration::from_millis(20), false);
    let stop = Arc::new(AtomicBool::new(false));
    let said = Arc::new(Mutex::new(Vec::new()));
    let calls = Arc::new(AtomicUsize::new(0));
    let c = calls.clone();
    let thread = spawn_rejoin(
        watcher,
        slots(vec!["2-1".into()], rejoin, &cams.counters),
        move |slot, usb| {
            assert_eq!(slot, 0);
            assert_eq!(usb.port_path, "2-1");
            c.fetch_add(1, Ordering::Relaxed);
            Ok::<_, String>(Scripted::new(u64::MAX))
        },
        stop.clone(),
        said.clone(),
    )
    .unwrap();
    // Lost after 20 frames (the driver's ENODEV), and said why.
    wait_for("the loss", || counters.lost.load(Ordering::Acquire));
    assert!(
        counters.loss_reason().contains("No such device"),
        "{}",
        counters.loss_reason()
    );
    assert!(cams.is_lost(0));
    // Unplugged, then back on its port: brought up, and streaming again.
    std::fs::remove_dir_all(sys.join("bus/usb/devices/2-1")).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    plug(&sys, "2-1", "843112070001");
    wait_for("the rejoin", || {
        counters.rejoins.load(Ordering::Relaxed) == 1
    });
    assert!(!cams.is_lost(0));
    let before = counters.delivered.load(Ordering::Relaxed);
    wait_for("frames after the rejoin", || {
        counters.delivered.load(Ordering::Relaxed) > before + 10
    });
    assert_eq!(calls.load(Ordering::Relaxed), 1);
    // A camera on a port that is no slot of the rig is named, not taken.
    plug(&sys, "3-1", "999");
    wait_for("the stranger", || {
        said.lock()
            .unwrap()
            .iter()
            .any(|l| l.contains("port 3-1 (serial 999), which is no slot"))
    });
    // An arrival while the slot streams is left alone.
    std::fs::remove_dir_all(sys.join("bus/usb/devices/3-1")).unwrap();
    let said_now = said.lock().unwrap().len();
    std::fs::write(sys.join("bus/usb/devices/2-1/serial"), "843112070002\n").unwrap();
    wait_for("the streaming slot's arrival", || {
        said.lock().unwrap()[said_now..]
            .iter()
            .any(|l| l.contains("still streaming"))
    });
    assert_eq!(calls.load(Ordering::Relaxed), 1);
    stop.store(true, Ordering::Relaxed);
    thread.join().unwrap();
    let said = said.lock().unwrap().clone();
    println!("{said:#?}");
    assert!(
        said.iter()
            .any(|l| l == "camera 0 at port 2-1: left the bus"),
        "{said:#?}"
    );
    assert!(
        said.iter().any(|l| l
            .contains("camera 0 at port 2-1: back (serial 843112070001), reconfigured, rejoining")),
        "{said:#?}"
    );
    drop(cams);
    let _ = std::fs::remove_dir_all(&sys);
}

#[test]
fn a_d415_lends_its_driver_buffers_to_the_pipeline_without_a_copy() {
    use democap::capture::Collected;
    use democap_board::v4l2::scripted_camera;
    let intrinsics = Intrinsics {
        size: FrameSize::new(4, 2).unwrap(),
        fx: 1.0,
        fy: 1.0,
        ppx: 2.0,
        ppy: 1.0,
    };
    let cam = scripted_camera(3, intrinsics, 100, 30, None);
    let (cams, _rejoin) = CameraThreads::start(vec![cam], &[], u64::MAX).unwrap();
    let mut seen = Vec::new();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(10) {
        let mut late = 0;
        let done = cams.counters[0].delivered.load(Ordering::Relaxed) == 30;
        if let Collected::Frame(buf) = cams.collect(
            0,
            Instant::now() + Duration::from_millis(100),
            |_| true,
            &mut late,
        ) {
            // The pixels are the lent buffers themselves; the copy buffers stay untouched.
            assert!(buf.lent.is_some());
            let fc = buf.meta.frame_counter;
            assert_eq!(buf.ir_pixels(), &[fc as u8; 8][..]);
            assert_eq!(buf.depth_pixels(), &[1000 + fc as u16; 8][..]);
            assert!(buf.ir.iter().all(|p| *p == 0));
            seen.push(fc);
            cams.release(0, buf);
        } else if done {
            break;
        }
    }
    // The scripted camera delivers as fast as it can, so the hand-off drops the oldest
    // frames (their buffers go back to the driver and are lent again); every frame read
    // holds its own pixels, in order, up to the last; none is lost uncounted.
    assert_eq!(cams.counters[0].delivered.load(Ordering::Relaxed), 30);
    assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
    assert_eq!(seen.last(), Some(&129), "{seen:?}");
    assert_eq!(seen.len() as u64 + cams.dropped(0), 30, "{seen:?}");
}
