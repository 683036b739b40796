//! The control endpoint and discovery of a running (simulated) box, on loopback.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream, UdpSocket};
use std::time::{Duration, Instant};

use democap::RunArgs;

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn http(port: u16, method: &str, path: &str) -> (u16, serde_json::Value) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: localhost\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let code: u16 = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap();
    let body = text.split("\r\n\r\n").nth(1).unwrap_or("");
    (
        code,
        serde_json::from_str(body).unwrap_or(serde_json::Value::Null),
    )
}

fn wait_for(port: u16) {
    let t = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "endpoint never came up"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn status_recording_errors_and_discovery() {
    let http_port = free_port();
    let disc_port = {
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        s.local_addr().unwrap().port()
    };
    let record_dir = std::env::temp_dir().join(format!("democap-rec-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&record_dir);
    let dir = record_dir.clone();
    let runner = std::thread::spawn(move || {
        democap::run::run(&RunArgs {
            frames: Some(400),
            udp: "off".into(),
            http: format!("127.0.0.1:{http_port}"),
            discovery: format!("127.0.0.1:{disc_port}"),
            status_interval_secs: 0.3,
            record_dir: dir,
            // The stream and export path with the simulator's truth (exact, flagged).
            model: "off".into(),
            // Every set complete even where the simulated cameras render slowly (qemu):
            // this tests the stream, not the deadline (tests/tests/camera_faults.rs does).
            set_deadline_ms: Some(2000.0),
            ..RunArgs::default()
        })
    });
    wait_for(http_port);
    // Poll rather than sleep: the loop's speed depends on the machine (and on emulation).
    let poll = |done: &dyn Fn(&serde_json::Value) -> bool| {
        let t = Instant::now();
        loop {
            let (_, s) = http(http_port, "GET", "/status");
            if done(&s) {
                return s;
            }
            assert!(
                t.elapsed() < Duration::from_secs(60),
                "status never got there: {s}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    poll(&|s| s["frames"].as_u64().unwrap_or(0) > 0);
    let (code, status) = http(http_port, "GET", "/status");
    assert_eq!(code, 200);
    assert!(status["frames"].as_u64().unwrap() > 0, "{status}");
    assert_eq!(status["cameras"].as_array().unwrap().len(), 4);
    assert_eq!(status["cameras"][0]["state"], "ok");
    assert!(status["latency_ms_p50"].as_f64().unwrap() > 0.0);
    // The refinement's counts: none with the simulator's truth for a model (no refinement
    // runs; tests/tests/refine_in_loop.rs counts them with the model).
    assert_eq!(status["measured_markers_per_set"], 0.0, "{status}");
    assert_eq!(status["segments_per_set"], 0.0, "{status}");
    // Nor a judgement of how well the cameras cover the performer.
    assert_eq!(
        status["joint_confidence"],
        serde_json::Value::Null,
        "{status}"
    );
    assert_eq!(status["coverage"], "unknown", "{status}");
    let sync = status["sync"].as_str().unwrap();
    assert!(
        sync.contains("camera 0: ") && sync.contains("ppm"),
        "{sync}"
    );
    let (code, config) = http(http_port, "GET", "/config");
    assert_eq!(code, 200);
    assert_eq!(config["frame_rate_hz"], 30.0);
    let (code, err) = http(http_port, "GET", "/nope");
    assert_eq!(code, 404);
    assert!(err["error"].as_str().unwrap().contains("/nope"));
    let (code, err) = http(http_port, "POST", "/status");
    assert_eq!(code, 405);
    assert!(err["error"].is_string());
    // No refinement runs with the simulator's truth for a model: no subject calibration.
    assert!(status["subject"].is_null(), "{status}");
    for (method, path) in [
        ("GET", "/subject"),
        ("PUT", "/subject"),
        ("POST", "/subject/reset"),
    ] {
        let (code, err) = http(http_port, method, path);
        assert_eq!(code, 409, "{method} {path}: {err}");
        assert!(
            err["error"].as_str().unwrap().contains("refinement"),
            "{err}"
        );
    }
    let (code, err) = http(http_port, "POST", "/subject/save");
    assert_eq!(code, 409, "{err}");
    assert!(
        err["error"].as_str().unwrap().contains("--subject"),
        "{err}"
    );
    let (code, _) = http(http_port, "DELETE", "/subject");
    assert_eq!(code, 405);
    let (code, _) = http(http_port, "POST", "/recording/start");
    assert_eq!(code, 202);
    let status = poll(&|s| s["recorded_frames"].as_u64().unwrap_or(0) > 12);
    assert!(status["recording"].is_string(), "{status}");
    let (code, _) = http(http_port, "POST", "/recording/stop");
    assert_eq!(code, 202);
    // Discovery answers with name, version and ports.
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    s.send_to(b"DMCP?", ("127.0.0.1", disc_port)).unwrap();
    let mut buf = [0u8; 1024];
    let (n, _) = s.recv_from(&mut buf).unwrap();
    let reply: serde_json::Value = serde_json::from_slice(&buf[..n]).unwrap();
    assert_eq!(reply["name"], "democap");
    assert_eq!(reply["http_port"].as_u64().unwrap(), http_port as u64);
    // Anything else gets no answer.
    s.send_to(b"hello", ("127.0.0.1", disc_port)).unwrap();
    s.set_read_timeout(Some(Duration::from_millis(300)))
        .unwrap();
    assert!(s.recv_from(&mut buf).is_err());
    runner.join().unwrap().unwrap();
    // The recording holds length-prefixed datagrams that decode.
    let file = std::fs::read_dir(&record_dir)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let bytes = std::fs::read(&file).unwrap();
    let mut pos = 0;
    let mut frames = 0;
    while pos < bytes.len() {
        let n = u16::from_le_bytes([bytes[pos], bytes[pos + 1]]) as usize;
        democap_core::wire::decode(&bytes[pos + 2..pos + 2 + n]).unwrap();
        pos += 2 + n;
        frames += 1;
    }
    assert!(frames > 10, "{frames} frames recorded");
    let _ = std::fs::remove_dir_all(&record_dir);
}

#[test]
fn a_bad_address_is_a_config_error() {
    let r = democap::run::run(&RunArgs {
        frames: Some(1),
        udp: "not-an-address".into(),
        ..RunArgs::default()
    });
    let e = r.unwrap_err();
    assert_eq!(e.exit_code(), 78);
    assert!(e.to_string().contains("--udp"), "{e}");
}

#[test]
fn osc_bundles_carry_every_joint() {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let port = s.local_addr().unwrap().port();
    let runner = std::thread::spawn(move || {
        democap::run::run(&RunArgs {
            frames: Some(5),
            fast: true,
            udp: "off".into(),
            http: "off".into(),
            discovery: "off".into(),
            osc: format!("127.0.0.1:{port}"),
            // The stream and export path with the simulator's truth (exact, flagged).
            model: "off".into(),
            // Every set complete even where the simulated cameras render slowly (qemu):
            // this tests the stream, not the deadline (tests/tests/camera_faults.rs does).
            set_deadline_ms: Some(2000.0),
            ..RunArgs::default()
        })
    });
    let mut buf = [0u8; 4096];
    let (n, _) = s.recv_from(&mut buf).unwrap();
    runner.join().unwrap().unwrap();
    let (_, packet) = rosc::decoder::decode_udp(&buf[..n]).unwrap();
    let rosc::OscPacket::Bundle(b) = packet else {
        panic!("not a bundle")
    };
    assert_eq!(b.content.len(), 19);
    let rosc::OscPacket::Message(m) = &b.content[0] else {
        panic!("not a message")
    };
    assert_eq!(m.addr, "/democap/joint/Hips");
    let rosc::OscType::Float(y) = m.args[1] else {
        panic!("y is not a float")
    };
    assert!(y > 700.0 && y < 1200.0, "hips at {y} mm");
}
