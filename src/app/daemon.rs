//! `birotor daemon`: the emergency controller (system 1, component 191) on MAVLink over UDP.
//! The mode logic is `flight::supervisor`; this file owns the sockets, the wall clock (only for
//! staleness) and the ground-station face.
use super::daemon_config::DaemonConfig;
use super::wire::{shutdown_signal, Wire};
use crate::flight::detector::{EscFlags, EscSample, Telemetry};
use crate::flight::law::LawKind;
use crate::flight::state::State;
use crate::flight::supervisor::{Command, Event, Events, Mode, Supervisor, Termination};
use crate::link::convert::{
    actuator_output_status, actuators_from_speeds, esc_info_from_message, esc_status_from_message,
    esc_status_from_telemetry_1_to_4, state_from_attitude_and_position,
    state_from_euler_and_position, state_from_odometry, EscStatus, RejectCounts, Rejected,
};
use crate::link::dialect::{
    MavAutopilot, MavCmd, MavFrame, MavModeFlag, MavResult, MavSeverity, MavState, MavType,
    ATTITUDE_DATA, ATTITUDE_QUATERNION_DATA, COMMAND_ACK_DATA, HEARTBEAT_DATA,
};
use crate::link::{
    DecodeCounters, Endpoint, LinkName, MavHeader, MavMessage, SigningKey, UdpLink, RECV_BUFFER_LEN,
};
use anyhow::Context;
use clap::Args;
use nalgebra::Vector3;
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
    /// The birotor law (overrides `supervisor.law`).
    #[arg(long)]
    pub law: Option<LawKind>,
    /// Write every frame sent and received to this tlog.
    #[arg(long)]
    pub tlog: Option<PathBuf>,
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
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
}

/// What the daemon drops and why; sent to the ground station as NAMED_VALUE_INT.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub st_nonfin: u64,
    pub st_range: u64,
    pub st_frame: u64,
    pub st_source: u64,
    pub st_stale: u64,
    pub cmd_unsup: u64,
    pub cmd_bad: u64,
    pub esc_lost: u64,
    pub esc_bad: u64,
}

#[derive(Debug, Clone, Copy)]
pub struct Step {
    pub t_us: u64,
    pub position: [f64; 3],
    pub reference: [f64; 3],
    pub speeds: [f64; 4],
}

#[derive(Debug, Clone, Default)]
pub struct DaemonReport {
    pub mode: Mode,
    pub law: Option<LawKind>,
    /// First detection: motor and vehicle time.
    pub detection: Option<(u8, u64)>,
    pub landing: Option<Vector3<f64>>,
    pub steps: Vec<Step>,
    pub latencies_ns: Vec<u32>,
    pub counters: Counters,
    pub decode: DecodeCounters,
}

pub fn main(a: DaemonArgs) -> anyhow::Result<()> {
    let mut cfg = DaemonConfig::load(&a.config, &a.sets)?;
    if let Some(l) = a.law {
        cfg.supervisor.law = l;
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
        ..Default::default()
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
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

struct Daemon {
    cfg: DaemonConfig,
    opts: DaemonOptions,
    sup: Supervisor,
    wire: Wire,
    vehicle: UdpLink,
    gcs: UdpLink,
    decode: DecodeCounters,
    rejects: RejectCounts,
    counters: Counters,
    last_state_wall: Option<Instant>,
    last_state_us: u64,
    stale: u8,
    odometry_seen: bool,
    attitude: Option<ATTITUDE_QUATERNION_DATA>,
    euler: Option<ATTITUDE_DATA>,
    report: DaemonReport,
    mode_tx: Option<watch::Sender<Mode>>,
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
    let wire = Wire::new(id.system_id, id.component_id, opts.tlog.as_deref(), signing)
        .context("creating the tlog")?;
    let mut d = Daemon {
        sup: cfg.supervisor(),
        wire,
        vehicle,
        gcs,
        decode: DecodeCounters::default(),
        rejects: RejectCounts::default(),
        counters: Counters::default(),
        last_state_wall: None,
        last_state_us: 0,
        stale: 0,
        odometry_seen: false,
        attitude: None,
        euler: None,
        report: DaemonReport {
            law: Some(cfg.supervisor.law),
            latencies_ns: Vec::with_capacity(if opts.latencies { 1 << 20 } else { 0 }),
            ..Default::default()
        },
        mode_tx,
        cfg,
        opts,
    };
    let hz = |f: f64| Duration::from_secs_f64(1.0 / f);
    let mut heartbeat = interval(hz(d.cfg.rates.heartbeat_hz));
    let mut status = interval(hz(d.cfg.rates.actuator_status_hz));
    let mut counters = interval(hz(d.cfg.rates.counters_hz));
    let mut watchdog = interval(Duration::from_secs_f64(d.cfg.period_s()));
    for t in [&mut heartbeat, &mut status, &mut counters, &mut watchdog] {
        t.set_missed_tick_behavior(MissedTickBehavior::Delay);
    }
    let mut vbuf = vec![0u8; RECV_BUFFER_LEN];
    let mut gbuf = vec![0u8; RECV_BUFFER_LEN];
    let mut msgs = Vec::with_capacity(16);
    tokio::pin!(stop);
    loop {
        tokio::select! {
            _ = &mut stop => break,
            r = d.vehicle.recv(&mut vbuf) => match r {
                Ok((n, _)) => {
                    let t0 = Instant::now();
                    d.wire.receive(LinkName::Vehicle, &vbuf[..n], &mut d.decode, &mut msgs);
                    for (h, m) in msgs.drain(..) {
                        d.on_vehicle(&h, &m, t0).await;
                    }
                }
                Err(e) => tracing::debug!("vehicle recv: {e}"),
            },
            r = d.gcs.recv(&mut gbuf) => match r {
                Ok((n, _)) => {
                    d.wire.receive(LinkName::Gcs, &gbuf[..n], &mut d.decode, &mut msgs);
                    for (h, m) in msgs.drain(..) {
                        d.on_gcs(&h, &m).await;
                    }
                }
                Err(e) => tracing::debug!("gcs recv: {e}"),
            },
            _ = heartbeat.tick() => d.heartbeat().await,
            _ = status.tick() => d.actuator_status().await,
            _ = counters.tick() => d.send_counters().await,
            _ = watchdog.tick() => d.watchdog().await,
        }
        d.wire.maybe_flush();
    }
    d.wire.flush();
    d.report.mode = d.sup.mode();
    d.report.counters = d.counters;
    d.report.decode = d.decode;
    Ok(d.report)
}

impl Daemon {
    fn is_vehicle(&self, h: &MavHeader) -> bool {
        h.system_id == u32::from(self.cfg.identity.vehicle_system_id)
            && h.component_id == self.cfg.identity.vehicle_component_id
    }

    fn for_us(&self, system: u8, component: u8) -> bool {
        let id = self.cfg.identity;
        (system == 0 || system == id.system_id) && (component == 0 || component == id.component_id)
    }

    async fn on_vehicle(&mut self, h: &MavHeader, m: &MavMessage, t0: Instant) {
        let is_state = matches!(
            m,
            MavMessage::ODOMETRY(_)
                | MavMessage::ATTITUDE_QUATERNION(_)
                | MavMessage::ATTITUDE(_)
                | MavMessage::LOCAL_POSITION_NED(_)
                | MavMessage::ESC_STATUS(_)
                | MavMessage::ESC_INFO(_)
                | MavMessage::ESC_TELEMETRY_1_TO_4(_)
        );
        if is_state && !self.is_vehicle(h) {
            self.counters.st_source += 1;
            tracing::warn!(
                "state from {}/{} dropped: not the vehicle",
                h.system_id,
                h.component_id
            );
            return;
        }
        match m {
            MavMessage::ODOMETRY(o) => {
                self.odometry_seen = true;
                let r = state_from_odometry(o);
                self.on_state(r, t0).await;
            }
            MavMessage::ATTITUDE_QUATERNION(a) if !self.odometry_seen => {
                self.attitude = Some(a.clone())
            }
            MavMessage::ATTITUDE(a) if !self.odometry_seen => self.euler = Some(a.clone()),
            MavMessage::LOCAL_POSITION_NED(p) if !self.odometry_seen => {
                let r = match (&self.attitude, &self.euler) {
                    (Some(a), _) => Some(state_from_attitude_and_position(a, p)),
                    (None, Some(e)) => Some(state_from_euler_and_position(e, p)),
                    _ => None,
                };
                if let Some(r) = r {
                    self.on_state(r, t0).await;
                }
            }
            MavMessage::ESC_STATUS(e) => match esc_status_from_message(e) {
                Ok(s) => self.on_esc(&s).await,
                Err(e) => self.esc_rejected(e),
            },
            MavMessage::ESC_INFO(e) => match esc_info_from_message(e) {
                Ok(i) => {
                    let flags = EscFlags {
                        time_us: i.time_usec,
                        failure_flags: i.failure_flags,
                        online: i.online,
                    };
                    let ev = self.sup.on_esc_flags(&flags);
                    self.events(&ev).await;
                }
                Err(e) => self.esc_rejected(e),
            },
            MavMessage::ESC_TELEMETRY_1_TO_4(e) => {
                // It carries no time stamp: take the latest state's vehicle time.
                let s = esc_status_from_telemetry_1_to_4(e, self.last_state_us);
                self.on_esc(&s).await;
            }
            MavMessage::COMMAND_LONG(c) if self.for_us(c.target_system, c.target_component) => {
                self.unsupported(c.command, c.target_component, false).await;
            }
            _ => {}
        }
    }

    async fn on_esc(&mut self, s: &EscStatus) {
        let sample = EscSample {
            time_us: s.time_usec,
            speed_rad_s: s.rpm_rad_s.map(f64::abs),
            current_a: s.current_a,
        };
        let ev = self.sup.on_esc(&sample);
        self.events(&ev).await;
    }

    fn esc_rejected(&mut self, e: Rejected) {
        self.counters.esc_bad += 1;
        tracing::debug!("ESC message dropped: {e}");
    }

    async fn on_state(&mut self, r: Result<(u64, State), Rejected>, t0: Instant) {
        let (t, state) = match r {
            Ok(x) => x,
            Err(e) => {
                self.rejects.count(&e);
                match e {
                    Rejected::NonFinite(_) => self.counters.st_nonfin += 1,
                    Rejected::Frame { .. } => self.counters.st_frame += 1,
                    _ => self.counters.st_range += 1,
                }
                let n = self.rejects.total();
                if n <= 10 || n.is_multiple_of(100) {
                    tracing::warn!("state dropped ({n} so far): {e}");
                }
                return;
            }
        };
        self.last_state_wall = Some(Instant::now());
        self.last_state_us = t;
        if self.stale > 0 {
            self.stale = 0;
            self.wire
                .status(&self.gcs, MavSeverity::MAV_SEVERITY_NOTICE, "state back")
                .await;
        }
        let (cmd, ev) = self.sup.step(t, &state);
        if cmd.send {
            self.actuate(t, &cmd).await;
            if self.opts.latencies
                && self.report.latencies_ns.len() < self.report.latencies_ns.capacity()
            {
                self.report
                    .latencies_ns
                    .push(t0.elapsed().as_nanos().min(u32::MAX as u128) as u32);
            }
        }
        if self.opts.record {
            let p = state.position;
            let r = self.sup.reference().unwrap_or(p);
            self.report.steps.push(Step {
                t_us: t,
                position: [p.x, p.y, p.z],
                reference: [r.x, r.y, r.z],
                speeds: cmd.speeds,
            });
        }
        self.events(&ev).await;
    }

    async fn actuate(&mut self, t: u64, cmd: &Command) {
        let omega_max = self.cfg.vehicle.max_rotor_speed_rad_s;
        let msg = MavMessage::HIL_ACTUATOR_CONTROLS(actuators_from_speeds(
            t,
            &cmd.speeds,
            omega_max,
            cmd.armed,
            self.opts.lockstep,
        ));
        self.wire.send(&self.vehicle, &msg).await;
    }

    async fn on_gcs(&mut self, _h: &MavHeader, m: &MavMessage) {
        match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(p)
                if self.for_us(p.target_system, p.target_component) =>
            {
                let ignore_position = p.type_mask.bits() & 0b111 != 0;
                let v = Vector3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
                if p.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED
                    || ignore_position
                    || !v.iter().all(|x| x.is_finite() && x.abs() < 1e4)
                {
                    self.counters.cmd_bad += 1;
                    tracing::warn!(
                        "position target dropped: {:?} frame, mask {:#x}",
                        p.coordinate_frame,
                        p.type_mask.bits()
                    );
                    return;
                }
                tracing::info!("new target {v:?}");
                self.sup.set_target(v);
            }
            MavMessage::COMMAND_LONG(c) if self.for_us(c.target_system, c.target_component) => {
                self.unsupported(c.command, c.target_component, true).await;
            }
            MavMessage::ODOMETRY(_)
            | MavMessage::LOCAL_POSITION_NED(_)
            | MavMessage::ATTITUDE_QUATERNION(_) => {
                // State is taken only from the vehicle link.
                self.counters.st_source += 1;
            }
            _ => {}
        }
    }

    async fn unsupported(&mut self, command: MavCmd, target_component: u8, from_gcs: bool) {
        if target_component == 0 {
            return; // a broadcast others may answer
        }
        self.counters.cmd_unsup += 1;
        tracing::warn!("unsupported command {command:?}");
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result: MavResult::MAV_RESULT_UNSUPPORTED,
            progress: 0,
            result_param2: 0,
            target_system: 0,
            target_component: 0,
        });
        let link = if from_gcs { &self.gcs } else { &self.vehicle };
        self.wire.send(link, &ack).await;
    }

    async fn events(&mut self, ev: &Events) {
        for e in ev.iter().copied() {
            let g = &self.gcs;
            let t = self.last_state_us;
            match e {
                Event::Mode(m) => {
                    if let Some(tx) = &self.mode_tx {
                        let _ = tx.send(m);
                    }
                    self.wire
                        .status(
                            g,
                            MavSeverity::MAV_SEVERITY_CRITICAL,
                            &format!("mode {}", m.name()),
                        )
                        .await;
                }
                Event::Failure {
                    detection,
                    off,
                    pair,
                    law,
                } => {
                    let text = match (off, pair) {
                        (Some(o), Some(p)) => format!(
                            "motor {} failed, {o} off: birotor {}, {}",
                            detection.motor,
                            p.label(),
                            law.name()
                        ),
                        _ => format!(
                            "motor {} failed ({})",
                            detection.motor,
                            detection.cause.name()
                        ),
                    };
                    self.wire
                        .status(g, MavSeverity::MAV_SEVERITY_CRITICAL, &text)
                        .await;
                    if self.report.detection.is_none() {
                        self.report.detection = Some((detection.motor, detection.time_us));
                        self.wire
                            .named_float(
                                g,
                                detection.time_us,
                                "detect_s",
                                detection.time_us as f64 * 1e-6,
                            )
                            .await;
                    }
                }
                Event::Plan { landing } => {
                    self.report.landing = Some(landing);
                    self.wire.named_float(g, t, "land_n", landing.x).await;
                    self.wire.named_float(g, t, "land_e", landing.y).await;
                    let text = format!("landing at N {:.2} E {:.2}", landing.x, landing.y);
                    self.wire
                        .status(g, MavSeverity::MAV_SEVERITY_INFO, &text)
                        .await;
                }
                Event::Terminated(why) => {
                    let text = match why {
                        Termination::FlyingMotorFailed(m) => {
                            format!("TERMINATE: motor {m} failed in birotor")
                        }
                        Termination::Tilt => "TERMINATE: tilt limit".to_string(),
                    };
                    self.wire
                        .status(g, MavSeverity::MAV_SEVERITY_EMERGENCY, &text)
                        .await;
                }
                Event::Engaged(l) => {
                    let text = format!("spin up: {} engaged", l.name());
                    self.wire
                        .status(g, MavSeverity::MAV_SEVERITY_INFO, &text)
                        .await;
                }
                Event::Touchdown => {
                    self.wire
                        .status(g, MavSeverity::MAV_SEVERITY_INFO, "touchdown: motors off")
                        .await;
                }
                Event::Telemetry(Telemetry::Lost) => {
                    self.counters.esc_lost += 1;
                    self.wire
                        .status(g, MavSeverity::MAV_SEVERITY_WARNING, "ESC telemetry lost")
                        .await;
                }
                Event::Telemetry(Telemetry::Ok) => {
                    self.wire
                        .status(g, MavSeverity::MAV_SEVERITY_INFO, "ESC telemetry ok")
                        .await;
                }
                Event::Telemetry(Telemetry::Waiting) => {}
            }
        }
    }

    /// Without fresh state: report once, hover thrust with zero torque, then a slow descent.
    async fn watchdog(&mut self) {
        let Some(last) = self.last_state_wall else {
            return;
        };
        if !matches!(self.sup.mode(), Mode::Nominal | Mode::Emergency) {
            return;
        }
        let stale_s = last.elapsed().as_secs_f64();
        let s = self.cfg.supervisor.stale;
        if stale_s < s.report_after_s {
            return;
        }
        if self.stale == 0 {
            self.stale = 1;
            self.counters.st_stale += 1;
            self.wire
                .status(
                    &self.gcs,
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "state stale: hover thrust",
                )
                .await;
            self.heartbeat().await;
        }
        if self.stale == 1 && stale_s >= s.descend_after_s {
            self.stale = 2;
            self.wire
                .status(
                    &self.gcs,
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "state stale: slow descent",
                )
                .await;
        }
        let cmd = self.sup.stale_command(stale_s);
        if cmd.send {
            let t = self.last_state_us;
            self.actuate(t, &cmd).await;
        }
    }

    async fn heartbeat(&mut self) {
        let mode = self.sup.mode();
        let status = match mode {
            _ if self.stale > 0 => MavState::MAV_STATE_CRITICAL,
            Mode::Waiting | Mode::Landed => MavState::MAV_STATE_STANDBY,
            Mode::Nominal => MavState::MAV_STATE_ACTIVE,
            Mode::Emergency => MavState::MAV_STATE_EMERGENCY,
            Mode::Terminated => MavState::MAV_STATE_FLIGHT_TERMINATION,
        };
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        base.set(
            MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            self.sup.last_command().armed,
        );
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: mode.number(),
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: base,
            system_status: status,
            mavlink_version: 3,
        });
        self.wire.send(&self.gcs, &hb).await;
        self.wire.send(&self.vehicle, &hb).await;
    }

    async fn actuator_status(&mut self) {
        if self.last_state_wall.is_none() {
            return;
        }
        let speeds = self.sup.last_command().speeds;
        let msg = MavMessage::ACTUATOR_OUTPUT_STATUS(actuator_output_status(
            self.last_state_us,
            &speeds,
            0b1111,
        ));
        self.wire.send(&self.gcs, &msg).await;
    }

    async fn send_counters(&mut self) {
        let c = self.counters;
        let d = self.decode;
        let t = self.last_state_us;
        let all = [
            ("rx_garbage", d.garbage_bytes + d.rejected_bytes),
            ("rx_crc", d.crc_errors),
            ("st_nonfin", c.st_nonfin),
            ("st_range", c.st_range),
            ("st_frame", c.st_frame),
            ("st_source", c.st_source),
            ("st_stale", c.st_stale),
            ("cmd_unsup", c.cmd_unsup),
            ("cmd_bad", c.cmd_bad),
            ("esc_lost", c.esc_lost),
            ("esc_bad", c.esc_bad),
        ];
        for (name, v) in all.into_iter().chain(self.wire.signing_counters().named()) {
            self.wire.named_int(&self.gcs, t, name, v).await;
        }
    }
}
