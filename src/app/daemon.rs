//! `birotor daemon`: the emergency controller (system 1, component 191) on MAVLink over UDP.
//! The mode logic is `flight::supervisor`; what to trust and obey is `node`; this file owns the
//! sockets and the wall clock, and only moves bytes and time.
mod node;

pub use node::{Counters, DaemonReport, Dest, Node, Outbox, Step};

use super::daemon_config::DaemonConfig;
use super::wire::{shutdown_signal, Wire};
use crate::flight::law::LawKind;
use crate::flight::supervisor::Mode;
use crate::link::{Endpoint, LinkName, SigningKey, UdpLink, RECV_BUFFER_LEN};
use anyhow::Context;
use clap::Args;
use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;
use tokio::sync::watch;
use tokio::time::{interval, Instant, MissedTickBehavior};

#[derive(Debug, Args)]
pub struct DaemonArgs {
    /// State in, actuators out (overrides `link.vehicle`).
    #[arg(long)]
    pub vehicle: Option<Endpoint>,
    /// Telemetry out, commands in (overrides `link.gcs`).
    #[arg(long)]
    pub gcs: Option<Endpoint>,
    #[arg(long, default_value = "config/daemon.toml")]
    pub config: PathBuf,
    /// Mark actuator commands as lockstep (the plant waits for each).
    #[arg(long)]
    pub lockstep: bool,
    /// Hand over to this chapter law after the recovery (overrides `supervisor.law`; without it
    /// the recovery also flies the landing, primary-axis, when the configuration says so).
    #[arg(long)]
    pub law: Option<LawKind>,
    /// Write every frame sent and received to this tlog.
    #[arg(long)]
    pub tlog: Option<PathBuf>,
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// The vehicle file (e.g. config/x450.toml) in place of the configuration's own (`--vehicle`
    /// is the vehicle's MAVLink endpoint).
    #[arg(long, value_name = "FILE")]
    pub vehicle_file: Option<std::path::PathBuf>,
    /// Keep the parameters a ground station sets (PARAM_SET) in this file, and start from it:
    /// the configuration file, then this file, then `--set`. Written atomically on every change.
    #[arg(long, value_name = "PATH")]
    pub params: Option<PathBuf>,
    /// MAVLink 2 signing key: a file holding the 32-byte secret as 64 hex digits. With it,
    /// everything sent is signed and unsigned, badly signed or replayed frames are dropped
    /// (except unsigned ones on the links `signing.allow_unsigned_links` names).
    #[arg(long, value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
}

#[derive(Debug, Clone, Default)]
pub struct DaemonOptions {
    pub lockstep: bool,
    pub tlog: Option<PathBuf>,
    /// Sign and check every frame (policy: the configuration's `[signing]`).
    pub signing_key: Option<SigningKey>,
    /// Keep each step's state, reference and command in the report (the demo draws them).
    pub record: bool,
    /// Keep receive-to-send times (the bench reads them).
    pub latencies: bool,
    /// Persist parameter changes here; the mask says which entries of `DAEMON_PARAMS` the file
    /// held at start-up.
    pub params: Option<(PathBuf, u128)>,
}

pub fn main(a: DaemonArgs) -> anyhow::Result<()> {
    let (mut cfg, persisted) = DaemonConfig::load_with_params(&a.config, a.params.as_deref(), &{
        let mut sets: Vec<String> = a
            .vehicle_file
            .iter()
            .map(|v| super::cli::vehicle_set("vehicle", v))
            .collect();
        sets.extend_from_slice(&a.sets);
        sets
    })?;
    if let Some(l) = a.law {
        cfg.supervisor.law = l;
        // As in the demo: the chapter's law flies the landing, the recovery hands over to it.
        if let Some(r) = cfg.supervisor.recovery.as_mut() {
            r.landing = None;
        }
    }
    let vehicle: Endpoint = match a.vehicle {
        Some(e) => e,
        None => cfg.link.vehicle.parse().context("link.vehicle")?,
    };
    let gcs: Endpoint = match a.gcs {
        Some(e) => e,
        None => cfg.link.gcs.parse().context("link.gcs")?,
    };
    let signing_key = a.signing_key.as_deref().map(SigningKey::load).transpose()?;
    let opts = DaemonOptions {
        lockstep: a.lockstep,
        tlog: a.tlog,
        signing_key,
        params: a.params.map(|p| (p, persisted)),
        ..Default::default()
    };
    let rt = super::runtime()?;
    rt.block_on(async move {
        let v = UdpLink::open(&vehicle)
            .await
            .with_context(|| format!("opening {vehicle}"))?;
        let g = UdpLink::open(&gcs)
            .await
            .with_context(|| format!("opening {gcs}"))?;
        tracing::info!(
            "daemon: vehicle {vehicle}, gcs {gcs}, law {}",
            cfg.supervisor.law.name()
        );
        let r = run(cfg, v, g, opts, None, shutdown_signal()).await?;
        tracing::info!("daemon stopped in {}", r.mode.name());
        Ok(())
    })
}

pub async fn run(
    cfg: DaemonConfig,
    vehicle: UdpLink,
    gcs: UdpLink,
    opts: DaemonOptions,
    mode_tx: Option<watch::Sender<Mode>>,
    stop: impl Future<Output = ()>,
) -> anyhow::Result<DaemonReport> {
    let id = cfg.identity;
    let signing = opts.signing_key.clone().map(|k| (k, &cfg.signing));
    let mut wire = Wire::new(id.system_id, id.component_id, opts.tlog.as_deref(), signing)
        .context("creating the tlog")?;
    let hz = |f: f64| Duration::from_secs_f64(1.0 / f);
    let mut heartbeat = interval(hz(cfg.rates.heartbeat_hz));
    let mut status = interval(hz(cfg.rates.actuator_status_hz));
    let mut counters = interval(hz(cfg.rates.counters_hz));
    let mut control = interval(Duration::from_secs_f64(cfg.period_s()));
    for t in [&mut heartbeat, &mut status, &mut counters, &mut control] {
        t.set_missed_tick_behavior(MissedTickBehavior::Delay);
    }
    let cfg_rates = cfg.rates;
    let mut node = Node::new(cfg, opts.lockstep, opts.record);
    if let Some((_, mask)) = &opts.params {
        node.set_persisted(*mask);
    }
    let mut latencies = Vec::with_capacity(if opts.latencies { 1 << 20 } else { 0 });
    let mut vbuf = vec![0u8; RECV_BUFFER_LEN];
    let mut gbuf = vec![0u8; RECV_BUFFER_LEN];
    let mut out = Outbox::with_capacity(64);
    let mut mode = node.mode();
    tokio::pin!(stop);
    loop {
        // When the datagram at hand arrived (receive-to-send latency starts there).
        let mut t0 = Instant::now();
        tokio::select! {
            _ = &mut stop => break,
            r = vehicle.recv(&mut vbuf) => match r {
                Ok((n, from)) => {
                    t0 = Instant::now();
                    node.on_datagram(LinkName::Vehicle, from, &vbuf[..n], t0.into_std(), &mut wire, &mut out)
                }
                Err(e) => tracing::debug!("vehicle recv: {e}"),
            },
            r = gcs.recv(&mut gbuf) => match r {
                Ok((n, from)) => {
                    t0 = Instant::now();
                    node.on_datagram(LinkName::Gcs, from, &gbuf[..n], t0.into_std(), &mut wire, &mut out)
                }
                Err(e) => tracing::debug!("gcs recv: {e}"),
            },
            _ = heartbeat.tick() => node.heartbeat(&mut out),
            _ = status.tick() => node.actuator_status(&mut out),
            _ = counters.tick() => {
                node.send_counters(&mut out);
                node.send_signing_counters(&wire.signing_counters(), &mut out);
            }
            _ = control.tick() => node.tick(Instant::now().into_std(), &mut out),
        }
        for (dest, msg) in &out.items {
            match *dest {
                Dest::Link(LinkName::Vehicle) => wire.send(&vehicle, msg).await,
                Dest::Link(LinkName::Gcs) => wire.send(&gcs, msg).await,
                Dest::To(LinkName::Vehicle, a) => wire.send_to(&vehicle, a, msg).await,
                Dest::To(LinkName::Gcs, a) => wire.send_to(&gcs, a, msg).await,
            }
        }
        if opts.latencies && out.actuated && latencies.len() < latencies.capacity() {
            latencies.push(t0.elapsed().as_nanos().min(u32::MAX as u128) as u32);
        }
        out.clear();
        if let Some(s) = node.take_streams() {
            // SET_MESSAGE_INTERVAL: the timers follow (a stream that is off keeps its timer and
            // sends nothing).
            heartbeat = interval(hz(s.heartbeat_hz));
            status = interval(hz(s
                .actuator_status_hz
                .unwrap_or(cfg_rates.actuator_status_hz)));
            counters = interval(hz(s.counters_hz.unwrap_or(cfg_rates.counters_hz)));
            for t in [&mut heartbeat, &mut status, &mut counters] {
                t.set_missed_tick_behavior(MissedTickBehavior::Delay);
            }
        }
        if let Some((path, _)) = &opts.params {
            if let Some(text) = node.take_params_file() {
                match crate::config::params::write_atomically(path, &text) {
                    Ok(()) => tracing::info!("parameters saved to {}", path.display()),
                    Err(e) => tracing::error!("saving parameters to {}: {e}", path.display()),
                }
            }
        }
        if node.mode() != mode {
            mode = node.mode();
            if let Some(tx) = &mode_tx {
                let _ = tx.send(mode);
            }
        }
        wire.maybe_flush();
    }
    wire.flush();
    let line = node.counter_line() + &signing_line(&wire);
    if line.is_empty() {
        tracing::info!("daemon counters: all zero");
    } else {
        tracing::info!("daemon counters:{line}");
    }
    let mut report = node.finish();
    report.latencies_ns = latencies;
    Ok(report)
}

fn signing_line(wire: &Wire) -> String {
    let mut s = String::new();
    for (name, v) in wire.signing_counters().named() {
        if v > 0 {
            s.push_str(&format!(" {name}={v}"));
        }
    }
    s
}
