//! The MAVLink edge end to end: sockets on ephemeral loopback ports, framing, tlog, conversions.
use std::net::SocketAddr;
use std::time::Duration;

use birotor::flight::state::State;
use birotor::link::convert::{self, Rejected};
use birotor::link::dialect::{MavFrame, MavModeFlag, MavState, HEARTBEAT_DATA, ODOMETRY_DATA};
use birotor::link::{decode, read_tlog, DecodeCounters, Framer, MavMessage, Tlog, UdpLink};
use nalgebra::{UnitQuaternion, Vector3};
use tokio::time::timeout;

const T: Duration = Duration::from_secs(5);

fn heartbeat(custom_mode: u32) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype: birotor::link::dialect::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: birotor::link::dialect::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn state() -> State {
    State {
        position: Vector3::new(3.0, -4.5, -20.25),
        velocity: Vector3::new(0.5, 1.25, -0.75),
        attitude: UnitQuaternion::from_euler_angles(0.2, -0.1, -1.3),
        body_rates: Vector3::new(0.05, -0.02, 18.0),
    }
}

async fn open(s: &str) -> UdpLink {
    UdpLink::open(&s.parse().unwrap()).await.unwrap()
}

async fn recv_msg(link: &UdpLink) -> (MavMessage, SocketAddr) {
    let mut buf = [0u8; 2048];
    let (n, from) = timeout(T, link.recv(&mut buf)).await.unwrap().unwrap();
    let mut c = DecodeCounters::default();
    let mut frames: Vec<_> = decode(&buf[..n], &mut c).map(|r| r.unwrap().msg).collect();
    assert_eq!(frames.len(), 1);
    (frames.remove(0), from)
}

#[tokio::test]
async fn udp_both_ways_and_second_peer_gets_replies() {
    let server = open("udpin:127.0.0.1:0").await;
    let port = server.local_addr().unwrap().port();
    let a = open(&format!("udpout:127.0.0.1:{port}")).await;
    let b = open(&format!("udpout:127.0.0.1:{port}")).await;
    let mut out = Vec::new();
    let mut fa = Framer::new(255, 1);
    let mut fs = Framer::new(1, 191);

    // Nobody heard yet: dropped and counted.
    fs.encode(&heartbeat(0), &mut out);
    assert_eq!(server.send(&out).await.unwrap(), 0);
    assert_eq!(server.counters().dropped_no_peer, 1);

    fa.encode(&heartbeat(1), &mut out);
    assert_eq!(a.send(&out).await.unwrap(), 1);
    let (msg, from_a) = recv_msg(&server).await;
    assert_eq!(msg, heartbeat(1));
    assert_eq!(from_a.port(), a.local_addr().unwrap().port());

    fs.encode(&heartbeat(2), &mut out);
    assert_eq!(server.send(&out).await.unwrap(), 1);
    assert_eq!(recv_msg(&a).await.0, heartbeat(2));

    // A second sender must not steal the first one's replies.
    fa.encode(&heartbeat(3), &mut out);
    b.send(&out).await.unwrap();
    let (_, from_b) = recv_msg(&server).await;
    assert_eq!(server.peers(), vec![from_b, from_a]);
    fs.encode(&heartbeat(4), &mut out);
    assert_eq!(server.send(&out).await.unwrap(), 2);
    assert_eq!(recv_msg(&a).await.0, heartbeat(4));
    assert_eq!(recv_msg(&b).await.0, heartbeat(4));

    let c = server.counters();
    assert_eq!((c.received, c.sent, c.send_errors), (2, 3, 0));
}

#[test]
fn garbage_and_two_frames_in_one_datagram() {
    let mut f = Framer::new(1, 1);
    let mut one = Vec::new();
    let mut two = Vec::new();
    f.encode(&heartbeat(10), &mut one);
    f.encode(
        &MavMessage::ODOMETRY(convert::odometry_from_state(5, &state())),
        &mut two,
    );
    let garbage = [0x00, 0x11, 0x22, 0x33, 0xFD, 0x05, 0xAA, 0x42, 0x99];
    let mut d = garbage.to_vec();
    d.extend_from_slice(&one);
    d.extend_from_slice(&[0x01, 0x02]);
    d.extend_from_slice(&two);

    let mut c = DecodeCounters::default();
    let mut msgs = Vec::new();
    let mut garbage_reported = 0;
    for item in decode(&d, &mut c) {
        match item {
            Ok(frame) => {
                assert!(d.windows(frame.raw.len()).any(|w| w == frame.raw));
                msgs.push(frame.msg);
            }
            Err(birotor::link::DecodeError::Garbage { bytes }) => garbage_reported += bytes,
            Err(e) => panic!("unexpected {e}"),
        }
    }
    assert_eq!(msgs.len(), 2);
    assert_eq!(msgs[0], heartbeat(10));
    assert!(matches!(msgs[1], MavMessage::ODOMETRY(_)));
    assert_eq!(c.frames_ok, 2);
    assert_eq!(c.garbage_bytes, (garbage.len() + 2) as u64);
    assert_eq!(garbage_reported as u64, c.garbage_bytes);
    assert_eq!(c.errors(), 0);
}

#[test]
fn tlog_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flight.tlog");
    let mut f = Framer::new(1, 191);
    let mut frame = Vec::new();
    let t0 = 1_700_000_000_000_000u64;
    let msgs: Vec<MavMessage> = (0..5)
        .map(|i| {
            if i % 2 == 0 {
                heartbeat(i)
            } else {
                MavMessage::ODOMETRY(convert::odometry_from_state(u64::from(i), &state()))
            }
        })
        .collect();
    {
        let mut log = Tlog::create(&path).unwrap();
        for (i, m) in msgs.iter().enumerate() {
            f.encode(m, &mut frame);
            log.record(t0 + i as u64 * 20_000, &frame).unwrap();
            log.maybe_flush(t0 + i as u64 * 20_000).unwrap();
        }
        log.flush().unwrap();
    }
    let back = read_tlog(&path).unwrap();
    assert_eq!(back.len(), msgs.len());
    for (i, ((t, m), want)) in back.iter().zip(&msgs).enumerate() {
        assert_eq!(*t, t0 + i as u64 * 20_000);
        // NaN covariances make ODOMETRY != itself; compare the encoded form instead.
        let (mut a, mut b) = (Vec::new(), Vec::new());
        Framer::new(1, 1).encode(m, &mut a);
        Framer::new(1, 1).encode(want, &mut b);
        assert_eq!(a, b);
    }
}

fn rel_close(a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
    (a - b).norm() <= 1e-5 * b.norm().max(1.0)
}

#[test]
fn odometry_round_trip_within_f32() {
    let s = state();
    let m = convert::odometry_from_state(123_456_789, &s);
    assert_eq!(m.frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
    assert_eq!(m.child_frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
    // Through the wire as well.
    let mut frame = Vec::new();
    Framer::new(1, 1).encode(&MavMessage::ODOMETRY(m), &mut frame);
    let mut c = DecodeCounters::default();
    let msg = decode(&frame, &mut c).next().unwrap().unwrap().msg;
    let MavMessage::ODOMETRY(m) = msg else {
        panic!("not odometry")
    };
    let (t, back) = convert::state_from_odometry(&m).unwrap();
    assert_eq!(t, 123_456_789);
    assert!(rel_close(&back.position, &s.position));
    assert!(rel_close(&back.velocity, &s.velocity));
    assert!(rel_close(&back.body_rates, &s.body_rates));
    assert!(back.attitude.angle_to(&s.attitude) < 1e-5);
    assert!(back.is_finite());
}

#[test]
fn body_frd_velocity_rotation_hand_computed() {
    // Pitched up 90°: body forward (x) points up (−z NED), body down (z) points north.
    // q = [cos 45°, 0, sin 45°, 0]. Body velocity (1, 2, 3) → NED (3, 2, −1).
    let h = std::f32::consts::FRAC_1_SQRT_2;
    let m = ODOMETRY_DATA {
        q: [h, 0.0, h, 0.0],
        vx: 1.0,
        vy: 2.0,
        vz: 3.0,
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        ..Default::default()
    };
    let (_, s) = convert::state_from_odometry(&m).unwrap();
    assert!(
        rel_close(&s.velocity, &Vector3::new(3.0, 2.0, -1.0)),
        "{}",
        s.velocity
    );
}

#[test]
fn odometry_rejections() {
    let good = convert::odometry_from_state(1, &state());
    let mut m = good.clone();
    m.x = f32::NAN;
    assert_eq!(
        convert::state_from_odometry(&m).unwrap_err(),
        Rejected::NonFinite("position")
    );
    let mut m = good.clone();
    m.rollspeed = f32::NEG_INFINITY;
    assert_eq!(
        convert::state_from_odometry(&m).unwrap_err(),
        Rejected::NonFinite("body rates")
    );
    for (frame, child) in [
        (MavFrame::MAV_FRAME_LOCAL_FRD, MavFrame::MAV_FRAME_LOCAL_NED),
        (MavFrame::MAV_FRAME_BODY_FRD, MavFrame::MAV_FRAME_BODY_FRD),
        (MavFrame::MAV_FRAME_LOCAL_NED, MavFrame::MAV_FRAME_LOCAL_ENU),
        (MavFrame::MAV_FRAME_LOCAL_NED, MavFrame::MAV_FRAME_GLOBAL),
    ] {
        let mut m = good.clone();
        m.frame_id = frame;
        m.child_frame_id = child;
        let err = convert::state_from_odometry(&m).unwrap_err();
        assert_eq!(err, Rejected::Frame { frame, child });
        assert_eq!(err.kind(), 0);
        assert!(!err.to_string().is_empty());
    }
    let mut m = good.clone();
    m.q = [0.5, 0.0, 0.0, 0.0];
    assert!(matches!(
        convert::state_from_odometry(&m),
        Err(Rejected::Quaternion(_))
    ));
}

#[test]
fn actuator_clamp_and_nan_counts() {
    let w_max = 900.0;
    let m = convert::actuators_from_speeds(77, &[450.0, 0.0, 900.0, 90.0], w_max, true, true);
    let c = convert::speeds_from_actuators(&m, w_max);
    assert_eq!(c.time_usec, 77);
    assert!(c.armed && c.lockstep);
    for (a, b) in c.speeds.iter().zip([450.0, 0.0, 900.0, 90.0]) {
        assert!((a - b).abs() < 1e-3);
    }
    assert_eq!((c.clamped, c.nan), (0, 0));

    let mut bad = m.clone();
    bad.controls[0] = f32::NAN;
    bad.controls[1] = -0.1;
    bad.controls[2] = 1.0001;
    bad.controls[3] = f32::INFINITY;
    let c = convert::speeds_from_actuators(&bad, w_max);
    assert_eq!(c.speeds, [0.0, 0.0, w_max, w_max]);
    assert_eq!((c.nan, c.clamped), (1, 3));

    let mut disarmed = m.clone();
    disarmed.mode = MavModeFlag::empty();
    let c = convert::speeds_from_actuators(&disarmed, w_max);
    assert!(!c.armed);
    assert_eq!(c.speeds, [0.0; 4]);
}
