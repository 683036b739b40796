//! The subject calibration of a running box: learnt from the simulated performer, shown in
//! `/status`, saved with `GET /subject` or `POST /subject/save` (to the `--subject` file),
//! given back with `PUT /subject` or `--subject FILE`, and reset with `POST /subject/reset`; bad files refused with the problem named and
//! nothing changed. (What the calibration gains in accuracy is measured by `democap-eval
//! refine` on the splits, model/README.md, not here.)

#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use democap::RunArgs;
use democap_core::body::MARKER_COUNT;
use democap_core::refine::{MARKER_SEGMENT, MARKER_TEMPLATE_MM, SubjectCalibration};
use democap_tests::FP32_MODEL;
use glam::Vec3;

/// The loop runs take the same cores; one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// (status code, body text)
fn http(port: u16, method: &str, path: &str, body: &str) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: localhost\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let code: u16 = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap();
    let body = text.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    (code, body.to_string())
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or(serde_json::Value::Null)
}

fn wait_for(port: u16) {
    let t = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "endpoint never came up"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn offset_mm(s: &SubjectCalibration, i: usize) -> f32 {
    s.template_mm[i].distance(Vec3::from(MARKER_TEMPLATE_MM[i]))
}

/// A right-foot marker (a segment the fits teach seldom) moved 40 mm along an axis, as if
/// fully taught there: of its markers and the three axes, the move that stays largest once
/// the calibration is in use (aligned onto the training template, which takes out the part
/// of a move that is a move of the whole foot). The marker, the calibration, and how far
/// the marker sits off the training template in use (mm).
fn moved_foot() -> (usize, SubjectCalibration, f32) {
    let mut best = None;
    for i in (0..MARKER_COUNT)
        .filter(|&i| MARKER_SEGMENT[i] as usize == democap_core::body::joint::RIGHT_FOOT)
    {
        for axis in [Vec3::X, Vec3::Y, Vec3::Z] {
            let mut s = SubjectCalibration::training();
            s.template_mm[i] += axis * 40.0;
            s.fits[i] = 50;
            let kept = offset_mm(&s.aligned(), i);
            if best.is_none_or(|(_, _, k)| kept > k) {
                best = Some((i, s, kept));
            }
        }
    }
    let best = best.unwrap();
    assert!(best.2 > 20.0, "{} mm kept", best.2);
    best
}

fn model_args(frames: u64) -> RunArgs {
    RunArgs {
        frames: Some(frames),
        // The fp32 file: the same on every host (int8 is slow on some).
        model: FP32_MODEL.into(),
        set_deadline_ms: Some(2000.0),
        udp: "off".into(),
        http: "off".into(),
        discovery: "off".into(),
        status_interval_secs: 0.2,
        ..RunArgs::default()
    }
}

#[test]
fn the_box_learns_the_subject_and_saves_loads_and_resets_it_over_http() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let port = free_port();
    // The performer's file, not there yet: the box learns from the training template.
    let dir = std::env::temp_dir().join(format!("democap-subject-http-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("performer.json");
    let f = file.clone();
    let runner = std::thread::spawn(move || {
        democap::run::run_with_report(&RunArgs {
            http: format!("127.0.0.1:{port}"),
            subject: Some(f),
            ..model_args(450)
        })
    });
    wait_for(port);
    let status = || json(&http(port, "GET", "/status", "").1);
    let poll = |what: &str, done: &dyn Fn(&serde_json::Value) -> bool| {
        let t = Instant::now();
        loop {
            let s = status();
            if done(&s["subject"]) {
                return s;
            }
            assert!(
                t.elapsed() < Duration::from_secs(120),
                "{what} never showed: {s}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    // The fits teach it where the simulated performer's markers sit.
    let s = poll("teaching", &|s| {
        s["taught_markers"].as_u64().unwrap_or(0) >= 10
    });
    let subject = &s["subject"];
    assert_eq!(subject["markers_with_template"], 46, "{s}");
    assert!(subject["taught_segments"].as_u64().unwrap() >= 2, "{s}");
    assert!(
        subject["teaching_fits_per_set"].as_f64().unwrap() > 0.0,
        "{s}"
    );
    let offset = subject["largest_offset_mm"].as_f64().unwrap();
    assert!(offset > 0.0 && offset < 60.0, "{s}");
    assert_eq!(subject["loads"], 0);
    assert_eq!(subject["file"], file.display().to_string());
    assert!(!file.exists());
    // Saved: a file that reads back, with what the status said.
    let (code, saved) = http(port, "GET", "/subject", "");
    assert_eq!(code, 200, "{saved}");
    let saved = democap::subject::parse(&saved).unwrap();
    assert!(saved.taught_markers() >= 10);
    // A bad file is refused with the problem named, and nothing is loaded.
    let mut bad = json(&democap::subject::to_json(&saved));
    bad["markers"][0]["segment"] = "LeftHand".into();
    let (code, e) = http(port, "PUT", "/subject", &bad.to_string());
    assert_eq!(code, 400, "{e}");
    assert!(
        json(&e)["error"].as_str().unwrap().contains("LeftHand"),
        "{e}"
    );
    let (code, e) = http(port, "PUT", "/subject", "not json");
    assert_eq!(code, 400, "{e}");
    // A calibration given back is used from the next frame set on.
    let (foot_marker, moved, loaded) = moved_foot();
    let (code, answer) = http(port, "PUT", "/subject", &democap::subject::to_json(&moved));
    assert_eq!(code, 202, "{answer}");
    poll("the load", &|s| s["loads"] == 1);
    let now = democap::subject::parse(&http(port, "GET", "/subject", "").1).unwrap();
    let foot = offset_mm(&now, foot_marker);
    assert!(
        foot > 0.7 * loaded,
        "the loaded foot marker is {foot} mm off the template, loaded {loaded}"
    );
    // Reset: the training template again, learning from scratch.
    let (code, _) = http(port, "POST", "/subject/reset", "");
    assert_eq!(code, 202);
    poll("the reset", &|s| s["resets"] == 1);
    let now = democap::subject::parse(&http(port, "GET", "/subject", "").1).unwrap();
    let foot = offset_mm(&now, foot_marker);
    assert!(
        foot < 0.4 * loaded,
        "after the reset the foot marker is {foot} mm off, loaded {loaded}"
    );
    let (code, e) = http(port, "GET", "/subject/reset", "");
    assert_eq!(code, 405, "{e}");
    // Saved to the performer's file, whole, for the next start (`--subject` loads it).
    let (code, answer) = http(port, "POST", "/subject/save", "");
    assert_eq!(code, 200, "{answer}");
    assert_eq!(json(&answer)["file"], file.display().to_string());
    let kept = democap::subject::load(&file).unwrap().unwrap();
    assert!(kept.validate().is_ok());
    poll("the save", &|s| s["saves"] == 1);
    let report = runner.join().unwrap().unwrap();
    assert_eq!((report.subject_loads, report.subject_resets), (1, 1));
    assert!(report.subject.is_some());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_subject_file_given_at_start_is_used_and_a_bad_one_stops_the_box_with_its_reason() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::env::temp_dir().join(format!("democap-subject-run-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("performer.json");
    let (foot_marker, moved, loaded) = moved_foot();
    std::fs::write(&file, democap::subject::to_json(&moved)).unwrap();
    let report = democap::run::run_with_report(&RunArgs {
        subject: Some(file.clone()),
        ..model_args(20)
    })
    .unwrap();
    assert_eq!(report.subject_loads, 1);
    let foot = offset_mm(&report.subject.unwrap(), foot_marker);
    assert!(
        foot > 0.7 * loaded,
        "the foot marker is {foot} mm off the template, loaded {loaded}"
    );

    // A performer without a file yet: the box runs, learning from the training template.
    let fresh = democap::run::run_with_report(&RunArgs {
        subject: Some(dir.join("nobody.json")),
        ..model_args(5)
    })
    .unwrap();
    assert_eq!(fresh.subject_loads, 0);
    let fails = |args: RunArgs| democap::run::run_with_report(&args).unwrap_err();
    // A file that is there but cannot be read (a folder), or is not a calibration, stops
    // the box with the reason.
    let e = fails(RunArgs {
        subject: Some(dir.clone()),
        ..model_args(5)
    });
    assert_eq!(e.exit_code(), 66, "{e}");
    let bad = dir.join("bad.json");
    let mut far = moved;
    far.template_mm[foot_marker] =
        Vec3::from(MARKER_TEMPLATE_MM[foot_marker]) + Vec3::new(0.0, 0.0, 80.0);
    std::fs::write(&bad, democap::subject::to_json(&far)).unwrap();
    let e = fails(RunArgs {
        subject: Some(bad),
        ..model_args(5)
    });
    assert_eq!(e.exit_code(), 65, "{e}");
    assert!(
        e.to_string().contains("bad.json") && e.to_string().contains("80.0 mm"),
        "{e}"
    );
    let e = fails(RunArgs {
        subject: Some(file.clone()),
        no_refine: true,
        ..model_args(5)
    });
    assert_eq!(e.exit_code(), 78, "{e}");
    assert!(e.to_string().contains("--subject"), "{e}");
    let e = fails(RunArgs {
        subject: Some(file),
        model: "off".into(),
        ..model_args(5)
    });
    assert_eq!(e.exit_code(), 78, "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
