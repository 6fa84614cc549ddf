//! `cargo bench --bench wire`: the MAVLink programs' speed on loopback UDP.
//!
//! 1. The 30 s case study over UDP in lockstep (SITL and daemon, each on its own sockets): wall
//!    time and multiple of real time.
//! 2. The daemon's receive-to-send time of one state → actuator answer, stamped in process.
//! 3. The loopback round trip seen by a plant player in another thread.
//! 4. Heap allocations per control tick in steady state (a counting allocator).
//! 5. The largest transport delay each law still lands with (lockstep demo runs).
//! 6. The daemon's resident memory as a separate process.
//! 7. MAVLink 2 signing: sign and verify of one ODOMETRY frame, and the case study of 1. with both
//!    programs signing and checking every frame.
//!
//! `cargo bench --bench wire -- NAME…` runs only the named sections (case_study, latency,
//! round_trip, delay, memory, signing).
use birotor::app::daemon::{self, DaemonOptions};
use birotor::app::daemon_config::DaemonConfig;
use birotor::app::sitl::{self, SitlOptions};
use birotor::flight::law::LawKind;
use birotor::flight::motor::Motor;
use birotor::link::convert::{esc_status_message, odometry_from_state};
use birotor::link::{decode, DecodeCounters, Endpoint, Framer, MavMessage, UdpLink};
use birotor::sim::vehicle::{FailureKind, ScheduledFailure, SimVehicle, SitlScenario};
use std::path::Path;
use std::time::{Duration, Instant};

#[path = "../tests/common/counting_alloc.rs"]
mod counting_alloc;

#[global_allocator]
static GLOBAL: counting_alloc::Counting = counting_alloc::Counting;

fn ep(s: &str) -> Endpoint {
    s.parse().expect("endpoint")
}

fn rt() -> tokio::runtime::Runtime {
    birotor::app::runtime().expect("runtime")
}

/// SITL and daemon in one runtime on loopback; returns wall seconds and the daemon's report.
async fn fly(
    scn: SitlScenario,
    cfg: DaemonConfig,
    sopts: SitlOptions,
    dopts: DaemonOptions,
) -> (f64, daemon::DaemonReport, sitl::SitlReport) {
    let v = UdpLink::open(&ep("udpin:127.0.0.1:0")).await.expect("bind");
    let port = v.local_addr().expect("addr").port();
    let sink = UdpLink::open(&ep("udpin:127.0.0.1:0")).await.expect("bind");
    let g = format!(
        "udpout:127.0.0.1:{}",
        sink.local_addr().expect("addr").port()
    );
    let dg = UdpLink::open(&ep(&g)).await.expect("gcs");
    let sg = UdpLink::open(&ep(&g)).await.expect("gcs");
    let sl = UdpLink::open(&ep(&format!("udpout:127.0.0.1:{port}")))
        .await
        .expect("link");
    let (done_tx, done_rx) = tokio::sync::watch::channel(false);
    let t0 = Instant::now();
    let s = async {
        let r = sitl::run(scn, sl, Some(sg), sopts, std::future::pending()).await;
        let _ = done_tx.send(true);
        r
    };
    let mut done = done_rx.clone();
    let d = daemon::run(cfg, v, dg, dopts, None, async move {
        let _ = done.wait_for(|x| *x).await;
    });
    let (s, d) = tokio::join!(s, d);
    (
        t0.elapsed().as_secs_f64(),
        d.expect("daemon"),
        s.expect("sitl"),
    )
}

fn lockstep(duration_s: f64) -> SitlOptions {
    SitlOptions {
        lockstep: true,
        speed: 1.0,
        delay: Duration::ZERO,
        duration_s: Some(duration_s),
        tlog: None,
        record: false,
        signing_key: None,
        esc_telemetry: true,
        autopilot: false,
    }
}

fn pct(v: &mut [u32], p: f64) -> f64 {
    v.sort_unstable();
    let i = ((v.len() as f64 - 1.0) * p).round() as usize;
    v.get(i).copied().unwrap_or(0) as f64 / 1000.0
}

fn case_study_over_udp() {
    let rt = rt();
    let mut walls = Vec::new();
    for _ in 0..7 {
        let scn =
            SitlScenario::load(Path::new("config/sitl-case-study.toml"), &[]).expect("scenario");
        let mut cfg =
            DaemonConfig::load(Path::new("config/daemon-case-study.toml"), &[]).expect("cfg");
        cfg.supervisor.law = LawKind::Pid;
        let dopts = DaemonOptions {
            lockstep: true,
            ..Default::default()
        };
        let (wall, _, _) = rt.block_on(fly(scn, cfg, lockstep(30.0), dopts));
        walls.push(wall);
    }
    walls.sort_by(f64::total_cmp);
    let med = walls[walls.len() / 2];
    println!(
        "case study 30 s over UDP, lockstep: median {:.1} ms (min {:.1}), {:.0}x real time",
        med * 1e3,
        walls[0] * 1e3,
        30.0 / med
    );
}

fn hover_with_failure(law: LawKind, delay_ms: f64) -> (SitlScenario, DaemonConfig) {
    let mut scn = SitlScenario::load(Path::new("config/sitl-hover.toml"), &[]).expect("scenario");
    scn.failures = vec![ScheduledFailure {
        t_s: 5.0,
        motor: Motor::ALL[1],
        kind: FailureKind::Off,
    }];
    let mut cfg = DaemonConfig::load(Path::new("config/daemon.toml"), &[]).expect("cfg");
    cfg.supervisor.law = law;
    cfg.supervisor.delay_compensation_ms = 2.0 * delay_ms;
    (scn, cfg)
}

fn daemon_latency_and_allocations() {
    let rt = rt();
    let (scn, cfg) = hover_with_failure(LawKind::Backstepping, 0.0);
    let dopts = DaemonOptions {
        lockstep: true,
        latencies: true,
        ..Default::default()
    };
    let (_, d, _) = rt.block_on(fly(scn.clone(), cfg.clone(), lockstep(60.0), dopts));
    let mut l = d.latencies_ns;
    let n = l.len();
    let (p50, p99, p999) = (pct(&mut l, 0.5), pct(&mut l, 0.99), pct(&mut l, 0.999));
    let max = l.last().copied().unwrap_or(0) as f64 / 1000.0;
    println!(
        "daemon receive-to-send ({n} ticks: hover, failure, birotor landing): p50 {p50:.1} µs, p99 {p99:.1} µs, p99.9 {p999:.1} µs, max {max:.1} µs"
    );
    // Allocations: count over a whole 60 s lockstep flight of both programs, then subtract a
    // 30 s one, so start-up and tear-down cancel and what is left is per tick.
    let count = |dur: f64| {
        let dopts = DaemonOptions {
            lockstep: true,
            ..Default::default()
        };
        counting_alloc::start();
        rt.block_on(fly(scn.clone(), cfg.clone(), lockstep(dur), dopts));
        counting_alloc::stop()
    };
    let (a30, a60) = (count(30.0), count(60.0));
    println!(
        "heap allocations, SITL + daemon in lockstep: {a30} for 30 s, {a60} for 60 s: {:.3} per control tick in steady state",
        (a60 as f64 - a30 as f64) / 3000.0
    );
}

/// A plant player in its own thread: sends ODOMETRY + ESC_STATUS, waits for the answer.
fn loopback_round_trip() {
    let cfg = DaemonConfig::load(Path::new("config/daemon.toml"), &[]).expect("cfg");
    let (port_tx, port_rx) = std::sync::mpsc::channel();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let daemon = std::thread::spawn(move || {
        rt().block_on(async move {
            let v = UdpLink::open(&ep("udpin:127.0.0.1:0")).await.expect("bind");
            let _ = port_tx.send(v.local_addr().expect("addr").port());
            let sink = UdpLink::open(&ep("udpin:127.0.0.1:0")).await.expect("bind");
            let g = UdpLink::open(&ep(&format!(
                "udpout:127.0.0.1:{}",
                sink.local_addr().expect("a").port()
            )))
            .await
            .expect("gcs");
            let opts = DaemonOptions {
                lockstep: true,
                ..Default::default()
            };
            let _ = daemon::run(cfg, v, g, opts, None, async {
                let _ = stop_rx.await;
            })
            .await;
        })
    });
    let port = port_rx.recv().expect("port");
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
    sock.connect(("127.0.0.1", port)).expect("connect");
    sock.set_read_timeout(Some(Duration::from_secs(2)))
        .expect("timeout");
    let scn = SitlScenario::load(Path::new("config/sitl-hover.toml"), &[]).expect("scenario");
    let omega_max = scn.vehicle.max_rotor_speed_rad_s;
    let mut veh = SimVehicle::new(&scn);
    let mut framer = Framer::new(1, 1);
    let mut out = Vec::new();
    let mut buf = vec![0u8; 65536];
    let mut counters = DecodeCounters::default();
    let mut rtt = Vec::with_capacity(6000);
    for _ in 0..6000 {
        let t = veh.time_us();
        let s = *veh.state();
        let e = veh.esc();
        let t0 = Instant::now();
        framer.encode(
            &MavMessage::ESC_STATUS(esc_status_message(
                t,
                &e.speed_rad_s,
                &e.voltage_v,
                &e.current_a,
            )),
            &mut out,
        );
        let _ = sock.send(&out);
        framer.encode(&MavMessage::ODOMETRY(odometry_from_state(t, &s)), &mut out);
        let _ = sock.send(&out);
        let mut cmd = None;
        while cmd.is_none() {
            let Ok(n) = sock.recv(&mut buf) else { break };
            for f in decode(&buf[..n], &mut counters).flatten() {
                if let MavMessage::HIL_ACTUATOR_CONTROLS(a) = f.msg {
                    if a.time_usec == t {
                        cmd = Some(
                            birotor::link::convert::speeds_from_actuators(&a, omega_max).speeds,
                        );
                    }
                }
            }
        }
        rtt.push(t0.elapsed().as_nanos() as u32);
        veh.advance(&cmd.unwrap_or([0.0; 4]));
    }
    let _ = stop_tx.send(());
    let _ = daemon.join();
    let (p50, p99, p999) = (
        pct(&mut rtt, 0.5),
        pct(&mut rtt, 0.99),
        pct(&mut rtt, 0.999),
    );
    let max = rtt.last().copied().unwrap_or(0) as f64 / 1000.0;
    println!("loopback round trip seen by a plant player (6000 ticks): p50 {p50:.1} µs, p99 {p99:.1} µs, p99.9 {p999:.1} µs, max {max:.1} µs");
}

fn largest_delay() {
    let rt = rt();
    for law in [LawKind::Pid, LawKind::Backstepping] {
        let mut best = None;
        for delay in [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 50.0] {
            let (scn, cfg) = hover_with_failure(law, delay);
            let mut sopts = lockstep(120.0);
            sopts.delay = Duration::from_secs_f64(delay / 1000.0);
            sopts.record = true;
            let (_, d, s) = rt.block_on(fly(
                scn,
                cfg,
                sopts,
                DaemonOptions {
                    lockstep: true,
                    ..Default::default()
                },
            ));
            let miss = match (s.touchdown, d.landing) {
                (
                    Some(birotor::sim::vehicle::VehicleEvent::Touchdown { north, east, .. }),
                    Some(l),
                ) => ((north - l.x).powi(2) + (east - l.y).powi(2)).sqrt(),
                _ => f64::INFINITY,
            };
            let ok = d.mode == birotor::flight::supervisor::Mode::Landed && miss <= 0.2;
            if ok {
                best = Some(delay);
            } else {
                break;
            }
        }
        match best {
            Some(d) => println!("largest delay each way that still lands within 0.2 m, {}: {d} ms (with compensation)", law.name()),
            None => println!("largest delay each way that still lands within 0.2 m, {}: none (fails at 0 ms)", law.name()),
        }
    }
}

fn resident_memory() {
    let bin = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/release/birotor");
    if !bin.exists() {
        println!("daemon resident memory: skipped (build target/release/birotor first)");
        return;
    }
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .unwrap_or(24540);
    let spawn = |args: &[&str]| std::process::Command::new(&bin).args(args).spawn();
    let v_in = format!("udpin:127.0.0.1:{port}");
    let v_out = format!("udpout:127.0.0.1:{port}");
    let Ok(mut d) = spawn(&["daemon", "--vehicle", &v_in, "--gcs", "udpout:127.0.0.1:9"]) else {
        println!("daemon resident memory: could not start the daemon");
        return;
    };
    std::thread::sleep(Duration::from_millis(200));
    let sitl = spawn(&[
        "sitl",
        "--link",
        &v_out,
        "--gcs",
        "udpout:127.0.0.1:9",
        "--duration-s",
        "3",
    ]);
    std::thread::sleep(Duration::from_millis(2000));
    let rss = std::fs::read_to_string(format!("/proc/{}/status", d.id()))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS"))
                .map(str::to_string)
        });
    let _ = d.kill();
    let _ = d.wait();
    if let Ok(mut s) = sitl {
        let _ = s.wait();
    }
    println!(
        "daemon resident memory, flying a real-time hover as a process: {}",
        rss.unwrap_or_else(|| "unknown".into())
    );
}

fn main() {
    // `cargo bench` passes --bench; other words name the sections to run (default: all).
    let only: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let run = |name: &str| only.is_empty() || only.iter().any(|o| o == name);
    if run("case_study") {
        case_study_over_udp();
    }
    if run("latency") {
        daemon_latency_and_allocations();
    }
    if run("round_trip") {
        loopback_round_trip();
    }
    if run("delay") {
        largest_delay();
    }
    if run("memory") {
        resident_memory();
    }
    if run("signing") {
        signing_cost();
    }
}

fn signing_cost() {
    use birotor::link::signing::{Signer, Verdict, Verifier};
    use birotor::link::SigningKey;
    let key = SigningKey::new([0x5a; 32]);
    let scn = SitlScenario::load(Path::new("config/sitl-hover.toml"), &[]).expect("scenario");
    let veh = SimVehicle::new(&scn);
    let msg = MavMessage::ODOMETRY(odometry_from_state(0, veh.state()));
    let mut framer = Framer::new(1, 1);
    let mut signer = Signer::new(key.clone());
    let verifier = Verifier::new(key.clone(), 64);
    let mut out = Vec::with_capacity(300);
    let n = 100_000u64;
    let now = 378_000_000_000;
    // Interleaved, best of 5: the machine is shared, the minimum is the cost.
    let (mut sign_ns, mut plain_ns) = (f64::INFINITY, f64::INFINITY);
    let mut ts = now;
    for _ in 0..5 {
        let t0 = Instant::now();
        for _ in 0..n {
            framer.encode(&msg, &mut out);
            std::hint::black_box(&out);
        }
        plain_ns = plain_ns.min(t0.elapsed().as_nanos() as f64 / n as f64);
        let t0 = Instant::now();
        for _ in 0..n {
            ts += 1;
            framer.encode_signed(&msg, &mut out, &mut signer, 0, ts);
            std::hint::black_box(&out);
        }
        sign_ns = sign_ns.min(t0.elapsed().as_nanos() as f64 / n as f64);
    }
    let signed_len = out.len();
    let frames: Vec<Vec<u8>> = (0..10_000u64)
        .map(|i| {
            let mut o = Vec::new();
            framer.encode_signed(&msg, &mut o, &mut signer, 0, ts + 1 + i);
            o
        })
        .collect();
    let mut verify_ns = f64::INFINITY;
    for _ in 0..5 {
        // A fresh table each time, so every frame is new on its stream.
        let mut v = verifier.clone();
        let t0 = Instant::now();
        let mut valid = 0u64;
        for f in &frames {
            valid += u64::from(v.verify(f, now) == Verdict::Valid);
        }
        verify_ns = verify_ns.min(t0.elapsed().as_nanos() as f64 / frames.len() as f64);
        assert_eq!(valid, frames.len() as u64);
    }
    println!(
        "signing, ODOMETRY frame ({signed_len} bytes signed), best of 5: encode {plain_ns:.0} ns, \
         encode+sign {sign_ns:.0} ns, verify {verify_ns:.0} ns"
    );

    let rt = rt();
    let mut walls = [Vec::new(), Vec::new()];
    for _ in 0..7 {
        for (signed, w) in walls.iter_mut().enumerate() {
            let scn = SitlScenario::load(Path::new("config/sitl-case-study.toml"), &[])
                .expect("scenario");
            let mut cfg =
                DaemonConfig::load(Path::new("config/daemon-case-study.toml"), &[]).expect("cfg");
            cfg.supervisor.law = LawKind::Pid;
            let k = (signed == 1).then(|| key.clone());
            let mut sopts = lockstep(30.0);
            sopts.signing_key = k.clone();
            let dopts = DaemonOptions {
                lockstep: true,
                signing_key: k,
                ..Default::default()
            };
            let (wall, d, _) = rt.block_on(fly(scn, cfg, sopts, dopts));
            assert!(d.steps.is_empty());
            w.push(wall);
        }
    }
    for w in walls.iter_mut() {
        w.sort_by(f64::total_cmp);
    }
    let (plain, signed) = (walls[0][3], walls[1][3]);
    println!(
        "case study 30 s over UDP, lockstep, median of 7: unsigned {:.1} ms, signed {:.1} ms ({:+.0} %)",
        plain * 1e3,
        signed * 1e3,
        (signed / plain - 1.0) * 100.0
    );
}
