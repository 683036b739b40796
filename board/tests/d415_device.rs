//! The D415 client and device state machine against recorded replies (no hardware): every
//! byte format from `democap_core::d415`, and arrival, configuration, streaming, loss and
//! return. What needs a real camera (USB transfers, V4L2 streaming) is not exercised here.
#![allow(clippy::unwrap_used, clippy::panic)] // test code: a panic is a failed test

use democap_board::d415::{Device, DeviceState, FakeTransport, Hwm, TransportError};
use democap_core::d415::{TABLE25_BYTES, crc32, opcode};

fn reply(op: u32, payload: &[u8]) -> Result<Vec<u8>, TransportError> {
    let mut r = op.to_le_bytes().to_vec();
    r.extend_from_slice(payload);
    Ok(r)
}

fn gvd() -> Vec<u8> {
    let mut p = vec![0u8; 200];
    p[12..16].copy_from_slice(&[1, 0, 16, 5]);
    p[48..54].copy_from_slice(&[0x84, 0x24, 0x12, 0x34, 0x56, 0x78]);
    p[166] = 1;
    p
}

fn table25(corrupt: bool) -> Vec<u8> {
    let mut t = vec![0u8; TABLE25_BYTES];
    t[2..4].copy_from_slice(&25u16.to_le_bytes());
    t[4..8].copy_from_slice(&((TABLE25_BYTES - 16) as u32).to_le_bytes());
    t[160..164].copy_from_slice(&(-55.0f32).to_le_bytes());
    let at = 256 + 16 * 3;
    for (k, v) in [612.5f32, 611.75, 423.9, 239.1].iter().enumerate() {
        t[at + 4 * k..at + 4 * k + 4].copy_from_slice(&v.to_le_bytes());
    }
    let crc = crc32(&t[16..]);
    t[12..16].copy_from_slice(&crc.to_le_bytes());
    if corrupt {
        t[400] ^= 0xff;
    }
    t
}

fn good_session() -> FakeTransport {
    let mut f = FakeTransport::default();
    f.replies.push_back(reply(opcode::GVD, &gvd()));
    f.replies
        .push_back(reply(opcode::GETINTCAL, &table25(false)));
    f.replies.push_back(reply(opcode::SET_CAM_SYNC, &[]));
    f.replies
        .push_back(reply(opcode::GET_CAM_SYNC, &2u32.to_le_bytes()));
    f
}

#[test]
fn arrival_configuration_streaming_loss_and_return() {
    let mut hwm = Hwm::new(good_session());
    let mut d = Device::arrived("2-1.3");
    d.configure(&mut hwm, 848, 480);
    let DeviceState::Configured { info, table } = &d.state else {
        panic!("{:?}", d.state)
    };
    assert_eq!(info.firmware, [5, 16, 0, 1]);
    assert!((table.baseline_mm - 55.0).abs() < 1e-4);
    // The four requests went out byte-exact: GVD, GETINTCAL 25, SET_CAM_SYNC slave, and
    // GET_CAM_SYNC to check the camera took it.
    let sent = &hwm.transport().requests;
    assert_eq!(sent.len(), 4);
    assert_eq!(&sent[3][..8], &[0x14, 0, 0xab, 0xcd, 0x6a, 0, 0, 0]);
    assert_eq!(
        &sent[1][..12],
        &[0x14, 0, 0xab, 0xcd, 0x15, 0, 0, 0, 25, 0, 0, 0]
    );
    assert_eq!(&sent[2][4..12], &[0x69, 0, 0, 0, 2, 0, 0, 0]);
    d.start_streaming();
    assert!(d.is_streaming());
    d.lost("video node vanished");
    assert!(matches!(d.state, DeviceState::Lost { .. }));
    d.returned();
    let mut again = Hwm::new(good_session());
    d.configure(&mut again, 848, 480);
    d.start_streaming();
    assert!(d.is_streaming());
    assert_eq!(d.log.len(), 7, "{:#?}", d.log);
    assert!(d.log[0].contains("2-1.3: arrived"));
    assert!(d.log[1].contains("firmware 5.16.0.1"));
}

#[test]
fn bad_replies_fail_the_camera_with_the_reason() {
    // A corrupt calibration table.
    let mut f = FakeTransport::default();
    f.replies.push_back(reply(opcode::GVD, &gvd()));
    f.replies
        .push_back(reply(opcode::GETINTCAL, &table25(true)));
    let mut d = Device::arrived("2-1.4");
    d.configure(&mut Hwm::new(f), 848, 480);
    let DeviceState::Failed { reason } = &d.state else {
        panic!("{:?}", d.state)
    };
    assert!(
        reason.contains("GETINTCAL 25") && reason.contains("CRC"),
        "{reason}"
    );
    // A camera error code in the reply.
    let mut f = FakeTransport::default();
    f.replies.push_back(Ok((-21i32).to_le_bytes().to_vec()));
    let mut d = Device::arrived("2-1.5");
    d.configure(&mut Hwm::new(f), 848, 480);
    let DeviceState::Failed { reason } = &d.state else {
        panic!("{:?}", d.state)
    };
    assert!(reason.contains("no data to return"), "{reason}");
    // A short reply.
    let mut f = FakeTransport::default();
    f.replies.push_back(reply(opcode::GVD, &gvd()[..50]));
    let mut d = Device::arrived("2-1.6");
    d.configure(&mut Hwm::new(f), 848, 480);
    assert!(matches!(&d.state, DeviceState::Failed { reason } if reason.contains("needs 167")));
    // No intrinsics for the mode.
    let mut d = Device::arrived("2-1.7");
    d.configure(&mut Hwm::new(good_session()), 1280, 720);
    assert!(matches!(&d.state, DeviceState::Failed { reason } if reason.contains("1280x720")));
    // Unplugged during configuration: lost, not failed.
    let mut f = FakeTransport::default();
    f.replies.push_back(Err(TransportError::Disconnected));
    let mut d = Device::arrived("2-1.8");
    d.configure(&mut Hwm::new(f), 848, 480);
    assert!(matches!(d.state, DeviceState::Lost { .. }));
    // Firmware too old for slave mode: refused by name, before any other command.
    let mut f = FakeTransport::default();
    let mut old = gvd();
    old[12..16].copy_from_slice(&[0, 14, 8, 5]); // stored last part first: 5.8.14.0
    f.replies.push_back(reply(opcode::GVD, &old));
    let mut d = Device::arrived("2-1.10");
    d.configure(&mut Hwm::new(f), 848, 480);
    assert!(
        matches!(&d.state, DeviceState::Failed { reason } if reason.contains("firmware 5.8.14.0 is older than 5.9.15.1")),
        "{:?}",
        d.state
    );
    // Slave mode not taken.
    let mut f = good_session();
    f.replies.pop_back();
    f.replies
        .push_back(reply(opcode::GET_CAM_SYNC, &0u32.to_le_bytes()));
    let mut d = Device::arrived("2-1.11");
    d.configure(&mut Hwm::new(f), 848, 480);
    assert!(
        matches!(&d.state, DeviceState::Failed { reason } if reason.contains("did not take slave sync mode (it reports mode 0)")),
        "{:?}",
        d.state
    );
    // No answer at all.
    let mut d = Device::arrived("2-1.9");
    d.configure(&mut Hwm::new(FakeTransport::default()), 848, 480);
    assert!(matches!(&d.state, DeviceState::Failed { reason } if reason.contains("in time")));
}
