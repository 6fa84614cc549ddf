//! README "Speed": 0 heap allocations per control tick in steady state, SITL + daemon in
//! lockstep over real loopback sockets (hover, motor 2 off at 5 s, birotor landing, on the
//! ground). A counting global allocator over the whole process: two flights that end in the same
//! mode, one longer, allocate exactly as much, so start-up and tear-down cancel and the extra
//! ticks allocated nothing. This binary holds this one test only, so nothing else allocates while it counts.
use birotor::app::daemon::{self, DaemonOptions};
use birotor::app::daemon_config::DaemonConfig;
use birotor::app::sitl::{self, SitlOptions};
use birotor::flight::motor::Motor;
use birotor::link::{Endpoint, UdpLink};
use birotor::sim::vehicle::{FailureKind, ScheduledFailure, SitlScenario};
use std::path::Path;
use std::time::Duration;

#[path = "common/counting_alloc.rs"]
mod counting_alloc;

#[global_allocator]
static GLOBAL: counting_alloc::Counting = counting_alloc::Counting;

fn ep(s: &str) -> Endpoint {
    s.parse().expect("endpoint")
}

/// Both programs in one current-thread runtime on loopback, lockstep, for `duration_s` of vehicle
/// time; returns the final mode's name.
async fn fly(duration_s: f64) -> &'static str {
    let mut scn = SitlScenario::load(Path::new("config/sitl-hover.toml"), &[]).expect("scenario");
    scn.failures = vec![ScheduledFailure {
        t_s: 5.0,
        motor: Motor::ALL[1],
        kind: FailureKind::Off,
    }];
    let cfg = DaemonConfig::load(Path::new("config/daemon.toml"), &[]).expect("daemon.toml");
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
    let sopts = SitlOptions {
        lockstep: true,
        speed: 1.0,
        delay: Duration::ZERO,
        duration_s: Some(duration_s),
        tlog: None,
        record: false,
        signing_key: None,
        esc_telemetry: true,
        autopilot: false,
    };
    let dopts = DaemonOptions {
        lockstep: true,
        ..Default::default()
    };
    let (done_tx, done_rx) = tokio::sync::watch::channel(false);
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
    s.expect("sitl");
    d.expect("daemon").mode.name()
}

#[test]
fn no_heap_allocation_per_control_tick() {
    let rt = birotor::app::runtime().expect("runtime");
    let count = |duration_s: f64| {
        counting_alloc::start();
        let mode = rt.block_on(fly(duration_s));
        (counting_alloc::stop(), mode)
    };
    // Within each mode, a longer flight allocates exactly as much as a shorter one: the extra
    // ticks allocate nothing. (A mode change may allocate once or twice: its STATUSTEXT.)
    // A first flight initialises what is initialised once per process (lazy statics, thread
    // locals, the logging call sites); it is not counted.
    count(2.0);
    for (short, long, mode) in [
        (2.0, 4.5, "NOMINAL"),
        (8.0, 12.0, "EMERGENCY"),
        (30.0, 60.0, "LANDED"),
    ] {
        let (a, ma) = count(short);
        let (b, mb) = count(long);
        assert_eq!((ma, mb), (mode, mode), "{short} s and {long} s");
        assert!(a > 0, "the counter counts");
        let ticks = ((long - short) * 100.0) as u64;
        assert_eq!(
            b,
            a,
            "{mode}: {a} allocations for {short} s, {b} for {long} s: {} per tick over {ticks}",
            (b as f64 - a as f64) / ticks as f64
        );
    }
}
