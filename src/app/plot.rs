//! `birotor plot`: the operator's after-flight view. A tlog (the daemon's, the SITL's or a ground
//! station's, such as MAVProxy's) drawn as the same figures the offline simulator and the demo
//! draw, with the mode changes and status texts it holds printed in vehicle time.
use crate::app::say;
use crate::flight::supervisor::Mode;
use crate::flight::vehicle::Vehicle;
use crate::link::convert::{position_from_target, speeds_from_actuators, state_from_odometry};
use crate::link::dialect::MavType;
use crate::link::{read_tlog, MavMessage};
use crate::sim::plot::{draw_all, RunSeries};
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct PlotArgs {
    /// The tlog to draw (`--tlog` of `birotor daemon`, `sitl` or `demo`, or a ground station's).
    pub tlog: PathBuf,
    /// Output folder: errors.png, path3d.png, motors.png.
    #[arg(long, default_value = "out/plot")]
    pub out: PathBuf,
    /// The vehicle file, for ω_max: HIL_ACTUATOR_CONTROLS carry ω/ω_max (used only where the log
    /// has no ACTUATOR_OUTPUT_STATUS, which is in rad/s).
    #[arg(long, default_value = "config/pelican.toml")]
    pub vehicle: PathBuf,
}

/// What a tlog holds, one sample per vehicle state (in vehicle time): the rotor speeds as last
/// heard before it, the reference interpolated between its stamps (NaN before the first).
#[derive(Debug, Default, Clone, PartialEq)]
pub struct FlightLog {
    pub t: Vec<f64>,
    pub position: Vec<[f64; 3]>,
    pub desired: Vec<[f64; 3]>,
    pub speeds: Vec<[f64; 4]>,
    /// (vehicle time s, what happened): the daemon's mode changes and every status text.
    pub events: Vec<(f64, String)>,
}

/// The flight in `records`. States come from ODOMETRY, or LOCAL_POSITION_NED where the log has
/// no ODOMETRY (a ground station's log); a state not newer than the last (a lockstep re-send) is
/// skipped. Rotor speeds from the daemon's ACTUATOR_OUTPUT_STATUS, or from HIL_ACTUATOR_CONTROLS
/// × `omega_max` where there is none (the SITL's log).
pub fn flight_log(records: &[(u64, MavMessage)], omega_max: f64) -> FlightLog {
    use MavMessage as M;
    let has = |f: fn(&MavMessage) -> bool| records.iter().any(|(_, m)| f(m));
    let odometry = has(|m| matches!(m, M::ODOMETRY(_)));
    let status = has(|m| matches!(m, M::ACTUATOR_OUTPUT_STATUS(_)));
    let mut log = FlightLog::default();
    let mut speeds = [f64::NAN; 4];
    let mut targets: Vec<(f64, [f64; 3])> = Vec::new();
    let mut now = 0.0;
    let mut mode: Option<u32> = None;
    for (_, m) in records {
        let state = match m {
            M::ODOMETRY(o) if odometry => state_from_odometry(o)
                .ok()
                .map(|(t, s)| (t as f64 * 1e-6, s.position.into())),
            M::LOCAL_POSITION_NED(p) if !odometry => {
                let v = [p.x, p.y, p.z].map(f64::from);
                v.iter()
                    .all(|x| x.is_finite())
                    .then_some((f64::from(p.time_boot_ms) * 1e-3, v))
            }
            M::ACTUATOR_OUTPUT_STATUS(a) => {
                for (w, x) in speeds.iter_mut().zip(a.actuator) {
                    *w = f64::from(x);
                }
                None
            }
            M::HIL_ACTUATOR_CONTROLS(h) if !status => {
                speeds = speeds_from_actuators(h, omega_max).speeds;
                None
            }
            M::POSITION_TARGET_LOCAL_NED(p) => {
                if let Some(r) = position_from_target(p) {
                    targets.push((f64::from(p.time_boot_ms) * 1e-3, r.into()));
                }
                None
            }
            M::HEARTBEAT(h) if h.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER => {
                if mode != Some(h.custom_mode) {
                    mode = Some(h.custom_mode);
                    let name = Mode::from_number(h.custom_mode).map_or("?", Mode::name);
                    log.events.push((now, format!("mode {name}")));
                }
                None
            }
            M::STATUSTEXT(s) => {
                let text = s.text.to_str().unwrap_or("?").trim_end_matches('\0');
                let sev = format!("{:?}", s.severity);
                let sev = sev.trim_start_matches("MAV_SEVERITY_");
                log.events.push((now, format!("{sev}: {text}")));
                None
            }
            _ => None,
        };
        if let Some((t, p)) = state {
            if log.t.last().is_some_and(|last| t <= *last) {
                continue;
            }
            now = t;
            log.t.push(t);
            log.position.push(p);
            log.speeds.push(speeds);
        }
    }
    log.desired = log.t.iter().map(|t| reference_at(&targets, *t)).collect();
    log
}

/// Targets further apart than this are not interpolated between (the stream was off).
const MAX_TARGET_GAP_S: f64 = 0.5;

/// The reference at `t`: the targets (a 20 Hz stream, in vehicle time) interpolated linearly,
/// held after the last one and across gaps; NaN before the first.
fn reference_at(targets: &[(f64, [f64; 3])], t: f64) -> [f64; 3] {
    let after = targets.partition_point(|(tt, _)| *tt <= t);
    match (after.checked_sub(1).map(|i| targets[i]), targets.get(after)) {
        (None, _) => [f64::NAN; 3],
        (Some((t0, p0)), Some((t1, p1))) if *t1 - t0 <= MAX_TARGET_GAP_S && *t1 > t0 => {
            let a = (t - t0) / (t1 - t0);
            [0, 1, 2].map(|i| p0[i] + a * (p1[i] - p0[i]))
        }
        (Some((_, p0)), _) => p0,
    }
}

pub fn main(a: PlotArgs) -> anyhow::Result<()> {
    let vehicle: Vehicle = crate::config::load(&a.vehicle)?;
    let records =
        read_tlog(&a.tlog).with_context(|| format!("reading tlog {}", a.tlog.display()))?;
    let log = flight_log(&records, vehicle.max_rotor_speed_rad_s);
    if log.t.is_empty() {
        anyhow::bail!(
            "{}: {} records and no vehicle state (ODOMETRY or LOCAL_POSITION_NED) to draw",
            a.tlog.display(),
            records.len()
        );
    }
    for (t, what) in &log.events {
        say!("{t:9.3} s  {what}");
    }
    let label = a
        .tlog
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("tlog");
    draw_all(
        &a.out,
        &[RunSeries {
            label,
            t: &log.t,
            position: &log.position,
            desired: &log.desired,
            speeds: &log.speeds,
            active: [true; 4],
        }],
    )?;
    let (t0, t1) = (log.t[0], log.t[log.t.len() - 1]);
    say!(
        "{} records, {} states from {t0:.3} s to {t1:.3} s: wrote {}/{{errors.png, path3d.png, motors.png}}",
        records.len(),
        log.t.len(),
        a.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::state::State;
    use crate::link::convert::{
        actuator_output_status, actuators_from_speeds, odometry_from_state, position_target,
    };
    use crate::link::dialect::HEARTBEAT_DATA;
    use nalgebra::Vector3;

    fn state_at(x: f64) -> State {
        let mut s = State::at_rest(Vector3::new(x, 0.0, -2.0));
        s.velocity.x = 1.0;
        s
    }

    #[test]
    fn samples_follow_the_states_and_hold_the_rest() {
        let hb = |mode| {
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: mode,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                ..Default::default()
            })
        };
        let odo = |us, x| MavMessage::ODOMETRY(odometry_from_state(us, &state_at(x)));
        let records: Vec<(u64, MavMessage)> = [
            hb(1),
            odo(10_000, 0.0),
            MavMessage::ACTUATOR_OUTPUT_STATUS(actuator_output_status(
                10_000,
                &[1.0, 2.0, 3.0, 4.0],
                0b1111,
            )),
            MavMessage::POSITION_TARGET_LOCAL_NED(position_target(
                15_000,
                &Vector3::new(5.0, 6.0, -7.0),
            )),
            MavMessage::POSITION_TARGET_LOCAL_NED(position_target(
                35_000,
                &Vector3::new(7.0, 6.0, -7.0),
            )),
            MavMessage::POSITION_TARGET_LOCAL_NED(position_target(
                1_000_000,
                &Vector3::new(0.0, 0.0, 0.0),
            )),
            odo(20_000, 0.01),
            odo(20_000, 0.01), // a lockstep re-send: skipped
            hb(2),
            odo(30_000, 0.02),
            hb(2),
            odo(40_000, 0.03),
        ]
        .into_iter()
        .enumerate()
        .map(|(i, m)| (i as u64, m))
        .collect();
        let log = flight_log(&records, 800.0);
        assert_eq!(log.t, vec![0.01, 0.02, 0.03, 0.04]);
        assert!(log.speeds[0][0].is_nan() && log.desired[0][0].is_nan());
        assert_eq!(log.speeds[1], [1.0, 2.0, 3.0, 4.0]);
        // Interpolated between 15 and 35 ms, held past the last target before a gap.
        assert!(
            (log.desired[1][0] - 5.5).abs() < 1e-9,
            "{:?}",
            log.desired[1]
        );
        assert!(
            (log.desired[2][0] - 6.5).abs() < 1e-9,
            "{:?}",
            log.desired[2]
        );
        assert_eq!(log.desired[3], [7.0, 6.0, -7.0]);
        assert!((log.position[2][0] - 0.02).abs() < 1e-6);
        let modes: Vec<_> = log.events.iter().map(|(t, e)| (*t, e.as_str())).collect();
        assert_eq!(modes, vec![(0.0, "mode NOMINAL"), (0.02, "mode EMERGENCY")]);
    }

    #[test]
    fn without_status_the_actuator_controls_give_the_speeds() {
        let s = state_at(0.0);
        let records = vec![
            (
                0,
                MavMessage::HIL_ACTUATOR_CONTROLS(actuators_from_speeds(
                    0,
                    &[400.0, 0.0, 200.0, 800.0],
                    800.0,
                    true,
                    false,
                )),
            ),
            (1, MavMessage::ODOMETRY(odometry_from_state(5_000, &s))),
        ];
        let log = flight_log(&records, 800.0);
        for (w, want) in log.speeds[0].iter().zip([400.0, 0.0, 200.0, 800.0]) {
            assert!((w - want).abs() < 1e-3, "{w} vs {want}");
        }
    }
}
