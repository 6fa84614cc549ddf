//! `birotor demo`: the whole story in one process and no set-up. The simulated vehicle and the
//! emergency controller, each on its own real UDP sockets on free loopback ports, hover, lose a
//! motor, detect it, switch to birotor flight and land; then a summary, a tlog and the figures.
use super::daemon::{self, DaemonOptions, DaemonReport};
use super::daemon_config::DaemonConfig;
use super::say;
use super::sitl::{self, SitlOptions, SitlReport};
use crate::flight::law::LawKind;
use crate::flight::motor::Motor;
use crate::flight::supervisor::Mode;
use crate::link::channels::Channels;
use crate::link::{Endpoint, SigningKey, UdpLink};
use crate::sim::plot::{draw_all, RunSeries};
use crate::sim::vehicle::{FailureKind, ScheduledFailure, SitlScenario, VehicleEvent};
use anyhow::Context;
use clap::{Args, ValueEnum};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::sync::watch;

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Failure {
    /// The motor stops.
    Off,
    /// The propeller is lost: the motor spins without thrust.
    Prop,
    /// Nothing fails: the vehicle hovers until a ground station lands it (MAV_CMD_NAV_LAND to
    /// component 191) or terminates it, or the flight's time runs out.
    None,
}

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Run against the wall clock instead of in lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// Also send telemetry to a ground station, e.g. udpout:127.0.0.1:14550.
    #[arg(long)]
    pub gcs: Option<Endpoint>,
    /// Hand over to this chapter law after the recovery (default: the daemon configuration's,
    /// whose recovery also flies the landing, primary-axis).
    #[arg(long)]
    pub law: Option<LawKind>,
    /// The vehicle file (e.g. config/x450.toml) for both the SITL and the daemon.
    #[arg(long, value_name = "FILE")]
    pub vehicle: Option<PathBuf>,
    /// The motor that fails (1-4), in the vehicle's own numbering.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u8).range(1..=4))]
    pub motor: u8,
    #[arg(long, value_enum, default_value = "off")]
    pub failure: Failure,
    /// Transport delay each way (ms), 0 to 10 000.
    #[arg(long, default_value_t = 0.0, value_parser = super::cli::delay_ms)]
    pub delay_ms: f64,
    /// Hover this long before the failure (s), 0 to 1e7.
    #[arg(long, default_value_t = 5.0, value_parser = super::cli::duration_s)]
    pub hover_s: f64,
    /// End the flight after this long (s) if it has not landed; default: the hover plus 120 s.
    #[arg(long, value_parser = super::cli::duration_s)]
    pub duration_s: Option<f64>,
    #[arg(long, default_value = "config/sitl-hover.toml")]
    pub scenario: PathBuf,
    #[arg(long, default_value = "config/daemon.toml")]
    pub config: PathBuf,
    /// Where the tlogs, figures and summary go.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// MAVLink 2 signing key file (64 hex digits) for both programs.
    #[arg(long, value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub law: &'static str,
    pub failed_motor: u8,
    pub failure: &'static str,
    pub final_mode: &'static str,
    pub detection_latency_ms: Option<f64>,
    /// Largest drop below the failure altitude in the 2 s after it.
    pub altitude_loss_m: Option<f64>,
    pub landing_error_m: Option<f64>,
    pub touchdown_speed_m_s: Option<f64>,
    pub max_tilt_deg: f64,
    /// The motor the daemon detected, and the motors stopped 2 s after the failure (the failed
    /// one and its opposite), in the vehicle's numbering.
    pub detected_motor: Option<u8>,
    pub stopped_motors: Vec<u8>,
    pub vehicle_time_s: f64,
    pub wall_time_s: f64,
}

pub fn main(a: DemoArgs) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let rt = super::runtime()?;
    let (s, d, law, ch) = rt.block_on(fly(&a))?;
    let summary = summarise(&a, &s, &d, law, &ch, started.elapsed().as_secs_f64());
    std::fs::write(
        a.out.join("summary.json"),
        serde_json::to_string_pretty(&summary)? + "\n",
    )?;
    figures(&a.out, &d, law)?;
    print_summary(&summary, &a.out);
    if summary.final_mode != "LANDED" {
        if matches!(a.failure, Failure::None) {
            anyhow::bail!(
                "the vehicle did not land (final mode {}): with --failure none it lands on a \
                 ground station's MAV_CMD_NAV_LAND to component 191 (--realtime --gcs ...)",
                summary.final_mode
            );
        }
        anyhow::bail!(
            "the vehicle did not land (final mode {})",
            summary.final_mode
        );
    }
    Ok(())
}

async fn fly(a: &DemoArgs) -> anyhow::Result<(SitlReport, DaemonReport, &'static str, Channels)> {
    let vsets: Vec<String> = a
        .vehicle
        .iter()
        .map(|v| super::cli::vehicle_set("vehicle", v))
        .collect();
    let mut cfg = DaemonConfig::load(&a.config, &vsets)?;
    if let Some(l) = a.law {
        cfg.supervisor.law = l;
        // The chapter's law flies the landing: recovery hands over to it.
        if let Some(r) = cfg.supervisor.recovery.as_mut() {
            r.landing = None;
        }
    }
    // What flies the landing: the recovery's primary-axis flight, or the chapter's law.
    let law = match &cfg.supervisor.recovery {
        Some(r) if r.landing.is_some() => "primary_axis",
        _ => cfg.supervisor.law.name(),
    };
    // The demo knows the delay it simulates: the daemon compensates the round trip.
    if cfg.supervisor.delay_compensation_ms == 0.0 {
        cfg.supervisor.delay_compensation_ms = 2.0 * a.delay_ms.max(0.0);
    }
    let signing_key = a.signing_key.as_deref().map(SigningKey::load).transpose()?;
    let mut scn = SitlScenario::load(&a.scenario, &vsets)?;
    let ch = Channels::new(&scn.vehicle);
    let kind = match a.failure {
        Failure::Off => Some(FailureKind::Off),
        Failure::Prop => Some(FailureKind::Prop),
        Failure::None => None,
    };
    // The vehicle's number names an internal motor through its geometry.
    let motor =
        scn.vehicle.geometry().by_number(a.motor).with_context(|| {
            format!("--motor {}: the vehicle has no motor {}", a.motor, a.motor)
        })?;
    scn.failures = kind
        .map(|kind| ScheduledFailure {
            t_s: a.hover_s,
            motor,
            kind,
        })
        .into_iter()
        .collect();
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;

    // The daemon listens on a free port; the vehicle sends there. Telemetry goes to the given
    // ground station, or to a sink of our own.
    let loopback: Endpoint = "udpin:127.0.0.1:0".parse()?;
    let vehicle_link = UdpLink::open(&loopback).await?;
    let port = vehicle_link.local_addr()?.port();
    let sink = UdpLink::open(&loopback).await?;
    let gcs: Endpoint = match &a.gcs {
        Some(g) => g.clone(),
        None => format!("udpout:127.0.0.1:{}", sink.local_addr()?.port()).parse()?,
    };
    let daemon_gcs = UdpLink::open(&gcs).await?;
    let sitl_gcs = UdpLink::open(&gcs).await?;
    let sitl_link = UdpLink::open(&format!("udpout:127.0.0.1:{port}").parse()?).await?;

    let (mode_tx, mut mode_rx) = watch::channel(Mode::Waiting);
    let (done_tx, done_rx) = watch::channel(false);
    let lockstep = !a.realtime;
    let sopts = SitlOptions {
        lockstep,
        speed: 1.0,
        delay: Duration::from_secs_f64(a.delay_ms.max(0.0) / 1000.0),
        duration_s: Some(a.duration_s.unwrap_or(a.hover_s + 120.0)),
        tlog: Some(a.out.join("sitl.tlog")),
        record: true,
        signing_key: signing_key.clone(),
        esc_telemetry: true,
        autopilot: false,
    };
    let dopts = DaemonOptions {
        lockstep,
        tlog: Some(a.out.join("daemon.tlog")),
        record: true,
        latencies: false,
        signing_key,
        params: None,
    };
    let landed = async move {
        while !matches!(*mode_rx.borrow(), Mode::Landed | Mode::Terminated) {
            if mode_rx.changed().await.is_err() {
                return;
            }
        }
        // Let the vehicle settle on the ground for a moment.
        tokio::time::sleep(Duration::from_millis(if lockstep { 50 } else { 500 })).await;
    };
    let sitl_task = async {
        let r = sitl::run(scn, sitl_link, Some(sitl_gcs), sopts, landed).await;
        let _ = done_tx.send(true);
        r
    };
    let mut done = done_rx.clone();
    let daemon_task = daemon::run(
        cfg,
        vehicle_link,
        daemon_gcs,
        dopts,
        Some(mode_tx),
        async move {
            let _ = done.wait_for(|d| *d).await;
        },
    );
    let drain = async {
        let mut buf = vec![0u8; crate::link::RECV_BUFFER_LEN];
        let mut d = done_rx.clone();
        loop {
            tokio::select! {
                _ = sink.recv(&mut buf) => {}
                _ = d.wait_for(|x| *x) => break,
            }
        }
    };
    let (s, d, ()) = tokio::join!(sitl_task, daemon_task, drain);
    Ok((s?, d?, law, ch))
}

fn summarise(
    a: &DemoArgs,
    s: &SitlReport,
    d: &DaemonReport,
    kind: &'static str,
    ch: &Channels,
    wall: f64,
) -> Summary {
    let fail_us = s.failures.iter().find_map(|e| match e {
        VehicleEvent::Failure { t_us, .. } => Some(*t_us),
        _ => None,
    });
    let latency = match (fail_us, d.detection) {
        (Some(f), Some((_, t))) => Some((t as f64 - f as f64) / 1000.0),
        _ => None,
    };
    let loss = fail_us.and_then(|f| {
        let z0 = s.samples.iter().find(|x| x.t_us >= f)?.position[2];
        let worst = s
            .samples
            .iter()
            .filter(|x| x.t_us >= f && x.t_us <= f + 2_000_000)
            .map(|x| x.position[2])
            .fold(z0, f64::max);
        Some(worst - z0)
    });
    let (landing_error, td_speed) = match s.touchdown {
        Some(VehicleEvent::Touchdown {
            vertical_speed,
            north,
            east,
            ..
        }) => (
            d.landing
                .map(|l| ((north - l.x).powi(2) + (east - l.y).powi(2)).sqrt()),
            Some(vertical_speed),
        ),
        _ => (None, None),
    };
    Summary {
        law: kind,
        failed_motor: a.motor,
        failure: match a.failure {
            Failure::Off => "motor off",
            Failure::Prop => "propeller lost",
            Failure::None => "none",
        },
        final_mode: d.mode.name(),
        detection_latency_ms: latency,
        altitude_loss_m: loss,
        landing_error_m: landing_error,
        touchdown_speed_m_s: td_speed,
        max_tilt_deg: s.max_tilt_after_failure_deg,
        detected_motor: d.detection.map(|(m, _)| ch.number(m)),
        stopped_motors: fail_us
            .and_then(|f| s.samples.iter().find(|x| x.t_us >= f + 2_000_000))
            .map(|x| {
                let mut v: Vec<u8> = Motor::ALL
                    .into_iter()
                    .filter(|m| x.speeds[m.index()] < 1.0)
                    .map(|m| ch.number(m))
                    .collect();
                v.sort_unstable();
                v
            })
            .unwrap_or_default(),
        vehicle_time_s: s.end_us as f64 * 1e-6,
        wall_time_s: wall,
    }
}

fn figures(out: &Path, d: &DaemonReport, kind: &'static str) -> anyhow::Result<()> {
    let t: Vec<f64> = d.steps.iter().map(|s| s.t_us as f64 * 1e-6).collect();
    let position: Vec<[f64; 3]> = d.steps.iter().map(|s| s.position).collect();
    let desired: Vec<[f64; 3]> = d.steps.iter().map(|s| s.reference).collect();
    let speeds: Vec<[f64; 4]> = d.steps.iter().map(|s| s.speeds).collect();
    draw_all(
        out,
        &[RunSeries {
            label: kind,
            t: &t,
            position: &position,
            desired: &desired,
            speeds: &speeds,
            active: [true; 4],
        }],
    )
}

fn print_summary(s: &Summary, out: &Path) {
    let opt = |v: Option<f64>, unit: &str, digits: usize| match v {
        Some(x) => format!("{x:.digits$} {unit}"),
        None => "n/a".to_string(),
    };
    if s.failure == "none" {
        say!("birotor demo: no failure, law {}", s.law);
    } else {
        say!(
            "birotor demo: motor {} {}, law {}",
            s.failed_motor,
            s.failure,
            s.law
        );
    }
    say!("  final mode           {}", s.final_mode);
    say!(
        "  detection latency    {}",
        opt(s.detection_latency_ms, "ms (vehicle time)", 0)
    );
    say!(
        "  altitude loss        {}",
        opt(s.altitude_loss_m, "m (in the 2 s after the failure)", 3)
    );
    say!(
        "  landing error        {}",
        opt(s.landing_error_m, "m from the planned point", 3)
    );
    say!(
        "  touchdown speed      {}",
        opt(s.touchdown_speed_m_s, "m/s", 2)
    );
    if s.failure == "none" {
        say!("  max tilt             n/a (no failure)");
    } else {
        say!(
            "  max tilt             {:.1}° (after the failure)",
            s.max_tilt_deg
        );
    }
    say!(
        "  flown                {:.1} s of vehicle time in {:.2} s of wall time",
        s.vehicle_time_s,
        s.wall_time_s
    );
    say!(
        "  wrote {}/{{summary.json, daemon.tlog, sitl.tlog, errors.png, path3d.png, motors.png}}",
        out.display()
    );
}
