//! Nominal quadrotor position controller (all four motors): a speed- and acceleration-limited
//! reference, position PD to a desired acceleration, thrust and desired attitude (tilt limited),
//! attitude PD on the quaternion error with gyroscopic compensation, and the quadrotor mixer.
use super::reference::Reference;
use super::rotors::{invert_quad_effective, max_squared_speed, QuadMix};
use super::state::State;
use super::vehicle::Vehicle;
use crate::config::{all_non_negative, all_positive, non_negative, positive, KeyError, Validate};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Relative margin that keeps a limited command off its bound after rounding.
const ROUNDING_MARGIN: f64 = 1e-9;

fn default_max_speed() -> f64 {
    3.0
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuadGains {
    /// Position PD (x, y, z), on acceleration: 1/s² and 1/s.
    pub position_kp: [f64; 3],
    pub position_kd: [f64; 3],
    /// Attitude PD (roll, pitch, yaw) on angular acceleration: τ = Ib·(kp·e + kd·(ωd − ω)) + ω×Ib·ω.
    pub attitude_kp: [f64; 3],
    pub attitude_kd: [f64; 3],
    pub max_tilt_deg: f64,
    /// The reference approaches the target no faster than this.
    #[serde(default = "default_max_speed")]
    pub max_speed_m_s: f64,
    /// ... and changes its velocity no faster than this.
    pub max_accel_m_s2: f64,
    /// Natural frequency of the critically damped filter that smooths the limited setpoint.
    pub smoothing_omega_n_rad_s: f64,
    /// The yaw reference turns toward the target yaw no faster than this.
    pub max_yaw_rate_deg_s: f64,
    /// Smallest commanded upward specific force, as a fraction of g (keeps the thrust pointing up).
    pub min_lift_fraction: f64,
}

impl Validate for QuadGains {
    fn validate(&self) -> Result<(), KeyError> {
        all_positive("position_kp", &self.position_kp)?;
        all_non_negative("position_kd", &self.position_kd)?;
        all_positive("attitude_kp", &self.attitude_kp)?;
        all_positive("attitude_kd", &self.attitude_kd)?;
        positive("max_tilt_deg", self.max_tilt_deg)?;
        if self.max_tilt_deg >= 90.0 {
            return Err(KeyError::new("max_tilt_deg", "must be below 90"));
        }
        crate::config::speed("max_speed_m_s", self.max_speed_m_s)?;
        positive("max_accel_m_s2", self.max_accel_m_s2)?;
        positive("smoothing_omega_n_rad_s", self.smoothing_omega_n_rad_s)?;
        positive("max_yaw_rate_deg_s", self.max_yaw_rate_deg_s)?;
        non_negative("min_lift_fraction", self.min_lift_fraction)?;
        if self.min_lift_fraction >= 1.0 {
            return Err(KeyError::new("min_lift_fraction", "must be below 1"));
        }
        Ok(())
    }
}

/// Where to go. A non-finite component (or yaw) holds the reference where it is on that axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadTarget {
    /// NED (m).
    pub position: Vector3<f64>,
    /// Heading (rad).
    pub yaw: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct QuadOutput {
    /// Rotor speed commands (rad/s).
    pub speeds: [f64; 4],
    /// A motor's command was clamped to [0, ω_max].
    pub saturated: bool,
    /// The roll/pitch torque was scaled down to keep every motor within [0, ω_max].
    pub tilt_limited: bool,
    /// The yaw torque was cut to keep every motor within [0, ω_max] (yaw has the lowest priority).
    pub yaw_limited: bool,
    /// The state was not finite: the previous command is held.
    pub invalid_state: bool,
    pub thrust_n: f64,
    pub torque_n_m: Vector3<f64>,
    /// The moving reference this step tracked.
    pub reference: Reference,
    pub yaw_reference: f64,
    /// Tilt of the desired attitude (rad).
    pub tilt_desired: f64,
}

#[derive(Debug, Clone, Copy)]
struct RefState {
    /// The limited setpoint, before smoothing.
    setpoint: Vector3<f64>,
    setpoint_velocity: Vector3<f64>,
    /// The smoothed reference the PD tracks.
    position: Vector3<f64>,
    velocity: Vector3<f64>,
    yaw: f64,
}

#[derive(Debug, Clone)]
pub struct QuadController {
    vehicle: Vehicle,
    inertia: Vector3<f64>,
    drag: Vector3<f64>,
    kp: Vector3<f64>,
    kd: Vector3<f64>,
    att_kp: Vector3<f64>,
    att_kd: Vector3<f64>,
    tan_max_tilt: f64,
    max_speed: f64,
    max_accel: f64,
    max_yaw_step: f64,
    smoothing_wn: f64,
    min_lift: f64,
    period_s: f64,
    reference: Option<RefState>,
    last: QuadOutput,
    /// Each rotor's effectiveness (1: healthy; a damaged propeller's k̂ in DEGRADED).
    effectiveness: [f64; 4],
}

/// Angle wrapped to (−π, π].
fn wrap(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

impl QuadController {
    pub fn new(gains: &QuadGains, vehicle: &Vehicle, period_s: f64) -> Self {
        Self {
            vehicle: vehicle.clone(),
            inertia: Vector3::from(vehicle.inertia_kg_m2),
            drag: Vector3::from(vehicle.translational_drag_n_s_m),
            kp: Vector3::from(gains.position_kp),
            kd: Vector3::from(gains.position_kd),
            att_kp: Vector3::from(gains.attitude_kp),
            att_kd: Vector3::from(gains.attitude_kd),
            tan_max_tilt: gains.max_tilt_deg.to_radians().tan(),
            max_speed: gains.max_speed_m_s,
            max_accel: gains.max_accel_m_s2,
            max_yaw_step: gains.max_yaw_rate_deg_s.to_radians() * period_s,
            smoothing_wn: gains.smoothing_omega_n_rad_s,
            min_lift: gains.min_lift_fraction * vehicle.gravity_m_s2,
            period_s,
            reference: None,
            last: QuadOutput::default(),
            effectiveness: [1.0; 4],
        }
    }

    /// Each rotor's effectiveness for the mixer and its limits: the fraction of its thrust (and
    /// reaction torque) it keeps, in (0, 1]; non-finite or non-positive values are taken as 1
    /// and the rest clamped to [0.01, 1].
    pub fn set_effectiveness(&mut self, e: [f64; 4]) {
        self.effectiveness = e.map(|k| {
            if k.is_finite() && k > 0.0 {
                k.clamp(0.01, 1.0)
            } else {
                1.0
            }
        });
    }

    pub fn effectiveness(&self) -> [f64; 4] {
        self.effectiveness
    }

    /// Restart the reference from the vehicle's state at the next step (e.g. on entering the mode).
    pub fn reset(&mut self) {
        self.reference = None;
    }

    /// Stop where the vehicle is: the reference at its position, at rest, so that the position
    /// loop brakes at once with all the authority it has (rather than along the speed- and
    /// acceleration-limited reference, which carries a 3 m/s climb 2 m on).
    pub fn stop(&mut self, state: &State) {
        self.reference = Some(RefState {
            setpoint: state.position,
            setpoint_velocity: Vector3::zeros(),
            position: state.position,
            velocity: Vector3::zeros(),
            yaw: state.euler().z,
        });
    }

    /// One control period.
    pub fn step(&mut self, state: &State, target: &QuadTarget) -> QuadOutput {
        if !state.is_finite() {
            self.last.invalid_state = true;
            return self.last;
        }
        let (reference, yaw_ref, yaw_rate) = self.advance_reference(state, target);
        let m = self.vehicle.mass_kg;
        let g = self.vehicle.gravity_m_s2;

        // Position PD with the reference's acceleration and the drag it implies fed forward.
        let e = reference.position - state.position;
        let de = reference.velocity - state.velocity;
        let acc = reference.acceleration
            + self.kp.component_mul(&e)
            + self.kd.component_mul(&de)
            + self.drag.component_mul(&reference.velocity) / m;

        // Specific thrust vector (NED): u·R·e3 = m·(g·e3 − a). Keep it up, then limit the tilt.
        let mut f = Vector3::new(-acc.x, -acc.y, (g - acc.z).max(self.min_lift));
        let horizontal = f.xy().norm();
        let max_h = f.z * self.tan_max_tilt;
        if horizontal > max_h {
            let k = max_h / horizontal;
            f.x *= k;
            f.y *= k;
        }
        let z_d = f.normalize();
        let (s, c) = yaw_ref.sin_cos();
        let y_d = z_d.cross(&Vector3::new(c, s, 0.0)).normalize();
        let x_d = y_d.cross(&z_d);
        let r_d = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_d, y_d, z_d]));
        let q_d = UnitQuaternion::from_rotation_matrix(&r_d);

        // Thrust along the body axis it acts on now.
        let body_z = state.attitude * Vector3::z();
        let mut thrust = (m * f.dot(&body_z)).max(0.0);

        // Attitude PD on the rotation from the body to the desired attitude, in body axes.
        let err = (state.attitude.inverse() * q_d).scaled_axis();
        let w = &state.body_rates;
        let w_d = state.attitude.inverse() * Vector3::new(0.0, 0.0, yaw_rate);
        let alpha = self.att_kp.component_mul(&err) + self.att_kd.component_mul(&(w_d - w));
        let iw = self.inertia.component_mul(w);
        let mut tau = self.inertia.component_mul(&alpha) + w.cross(&iw);
        let tilt_limited = self.limit_tilt_torque(&mut thrust, &mut tau);
        let (lo, hi) = self.yaw_torque_range(thrust, &tau);
        let yaw_limited = tau.z < lo || tau.z > hi;
        tau.z = tau.z.min(hi).max(lo);

        let inv = invert_quad_effective(&self.vehicle, thrust, &tau, &self.effectiveness);
        self.last = QuadOutput {
            speeds: inv.speeds,
            saturated: inv.saturated,
            tilt_limited,
            yaw_limited,
            invalid_state: false,
            thrust_n: thrust,
            torque_n_m: tau,
            reference,
            yaw_reference: yaw_ref,
            tilt_desired: z_d.z.clamp(-1.0, 1.0).acos(),
        };
        self.last
    }

    /// Move the reference one period toward the target: a speed- and acceleration-limited
    /// setpoint that brakes so as to stop on the target, smoothed by a critically damped
    /// second-order filter (bounded jerk, and no overshoot of the speed limit). Returns the
    /// filtered reference, its yaw and yaw rate.
    fn advance_reference(&mut self, state: &State, target: &QuadTarget) -> (Reference, f64, f64) {
        let t = self.period_s;
        let max_speed = self.max_speed;
        let r = self.reference.get_or_insert_with(|| {
            // Start where the vehicle is, moving as it moves (within the limit), for a smooth entry.
            let v = state.velocity;
            let v = v * (max_speed / v.norm()).min(1.0);
            RefState {
                setpoint: state.position,
                setpoint_velocity: v,
                position: state.position,
                velocity: v,
                yaw: state.euler().z,
            }
        });
        let mut goal = target.position;
        for k in 0..3 {
            if !goal[k].is_finite() {
                goal[k] = r.setpoint[k];
            }
        }
        let d = goal - r.setpoint;
        let dist = d.norm();
        let a = self.max_accel;
        // Largest speed that can still stop within `dist` at deceleration a, sampled at t.
        let v_stop = a * (-0.5 * t + (0.25 * t * t + 2.0 * dist / a).sqrt());
        let speed = max_speed.min(v_stop).min(dist / t);
        let v_goal = if dist > 0.0 {
            d * (speed / dist)
        } else {
            Vector3::zeros()
        };
        let mut dv = v_goal - r.setpoint_velocity;
        let dv_max = a * t;
        if dv.norm() > dv_max {
            dv *= dv_max / dv.norm();
        }
        let v_new = r.setpoint_velocity + dv;
        r.setpoint += (r.setpoint_velocity + v_new) * (0.5 * t);
        r.setpoint_velocity = v_new;

        // y'' = ωn²(s − y) − 2ωn·y', exact over the period with the setpoint s held.
        let wn = self.smoothing_wn;
        let e0 = r.position - r.setpoint;
        let c = r.velocity + e0 * wn;
        let decay = (-wn * t).exp();
        r.position = r.setpoint + (e0 + c * t) * decay;
        r.velocity = (r.velocity - c * (wn * t)) * decay;
        let acceleration = (r.setpoint - r.position) * (wn * wn) - r.velocity * (2.0 * wn);

        let yaw_step = if target.yaw.is_finite() {
            wrap(target.yaw - r.yaw).clamp(-self.max_yaw_step, self.max_yaw_step)
        } else {
            0.0
        };
        r.yaw = wrap(r.yaw + yaw_step);
        let reference = Reference {
            position: r.position,
            velocity: r.velocity,
            acceleration,
        };
        (reference, r.yaw, yaw_step / t)
    }

    /// Scale the roll and pitch torques (together, keeping their direction) so that no motor
    /// leaves [0, ω_max] at this thrust: attitude before yaw. Healthy, the thrust is kept; with a
    /// damaged rotor (DEGRADED) the collective gives first, down to half the weakest rotor's
    /// reach: its top is e·ω_max², so the thrust that brakes a descent would otherwise take all
    /// of the room its roll and pitch need (campaign-partial.toml seed 5 run 5132: the damaged
    /// rotor at its top for 150 ms, the tilt from 6 to 48°). True if the torque was scaled.
    fn limit_tilt_torque(&self, u: &mut f64, tau: &mut Vector3<f64>) -> bool {
        let mix = QuadMix::new(&self.vehicle, *u, tau);
        let mut a = mix.thrust;
        // The weakest rotor bounds the room: it reaches e_i·ω_max² of squared-speed share.
        let e_min = self.effectiveness.iter().copied().fold(1.0, f64::min);
        let top = e_min * max_squared_speed(&self.vehicle);
        let need = mix.pair24.abs().max(mix.pair13.abs());
        if e_min < 1.0 && a > 0.0 && need > top - a && a > 0.5 * top {
            let given = (top - need).max(0.5 * top);
            *u *= given / a;
            a = given;
        }
        let room = a.min(top - a).max(0.0);
        if need <= room {
            return false;
        }
        // Stay a rounding error inside the bound so the mixer sees no clamp.
        let k = room / need * (1.0 - ROUNDING_MARGIN);
        tau.x *= k;
        tau.y *= k;
        true
    }

    /// Yaw torques that keep every motor within [0, ω_max] for this thrust and roll/pitch torque
    /// (the mixer of `invert_quad`); (0, 0) when roll and pitch already saturate.
    fn yaw_torque_range(&self, u: f64, tau: &Vector3<f64>) -> (f64, f64) {
        let wmax2 = max_squared_speed(&self.vehicle);
        let mix = QuadMix::new(&self.vehicle, u, tau);
        // s_i = base_i + sign_i·y: the y that keep each s_i within [0, ω_max²].
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for ((base, sign), e) in mix
            .squared_without_yaw()
            .into_iter()
            .zip(mix.yaw_sign())
            .zip(self.effectiveness)
        {
            let top = e * wmax2;
            let (y0, y1) = if sign > 0.0 {
                (-base, top - base)
            } else {
                (base - top, base)
            };
            lo = lo.max(y0);
            hi = hi.min(y1);
        }
        if lo > hi || lo > 0.0 || hi < 0.0 {
            return (0.0, 0.0);
        }
        let shrink = 1.0 - ROUNDING_MARGIN;
        (
            QuadMix::yaw_torque(&self.vehicle, lo) * shrink,
            QuadMix::yaw_torque(&self.vehicle, hi) * shrink,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::plant::Plant;
    use std::path::Path;

    fn root(file: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join(file)
    }

    fn vehicle() -> Vehicle {
        crate::config::load(&root("config/pelican.toml")).expect("pelican.toml")
    }

    fn gains() -> QuadGains {
        crate::config::load(&root("config/quad.toml")).expect("quad.toml")
    }

    const PLANT_DT: f64 = 1e-3;
    const PERIOD: f64 = 0.01;

    #[derive(Default, Debug)]
    struct Run {
        max_error: f64,
        peak_speed: f64,
        saturated: bool,
        tilt_limited: bool,
        yaw_limited: bool,
        max_tilt: f64,
        /// Last time the position error was above the settle bound.
        last_unsettled_s: f64,
        final_state: Option<State>,
    }

    /// The real plant at 1 kHz, the controller at 100 Hz with zero-order hold.
    fn fly(start: State, target: QuadTarget, seconds: f64, settle_m: f64) -> Run {
        let v = vehicle();
        let mut plant = Plant::new(v.clone(), start, false);
        let mut ctl = QuadController::new(&gains(), &v, PERIOD);
        let per = (PERIOD / PLANT_DT).round() as usize;
        let mut run = Run::default();
        let mut cmd = [0.0; 4];
        for k in 0..(seconds / PLANT_DT).round() as usize {
            if k % per == 0 {
                let out = ctl.step(plant.state(), &target);
                cmd = out.speeds;
                run.saturated |= out.saturated;
                run.yaw_limited |= out.yaw_limited;
                run.tilt_limited |= out.tilt_limited;
            }
            plant.step(&cmd, PLANT_DT);
            let s = plant.state();
            let err = (s.position - target.position).norm();
            run.max_error = run.max_error.max(err);
            run.peak_speed = run.peak_speed.max(s.velocity.norm());
            run.max_tilt = run.max_tilt.max(s.tilt());
            if err > settle_m {
                run.last_unsettled_s = (k + 1) as f64 * PLANT_DT;
            }
        }
        run.final_state = Some(*plant.state());
        run
    }

    #[test]
    fn shipped_gains_are_valid() {
        gains().validate().expect("valid");
    }

    #[test]
    fn hover_holds_position() {
        let p = Vector3::new(1.0, -2.0, -5.0);
        let run = fly(
            State::at_rest(p),
            QuadTarget {
                position: p,
                yaw: 0.0,
            },
            20.0,
            0.02,
        );
        eprintln!("hover: {run:?}");
        assert!(run.max_error < 0.02, "{}", run.max_error);
        assert!(!run.saturated && !run.yaw_limited);
    }

    #[test]
    fn hover_recovers_from_a_disturbed_start() {
        let p = Vector3::new(0.0, 0.0, -5.0);
        let mut start = State::at_rest(p);
        start.attitude = UnitQuaternion::from_euler_angles(0.1, -0.08, 0.3);
        start.body_rates = Vector3::new(0.5, -0.3, 0.4);
        start.velocity = Vector3::new(0.5, 0.2, -0.3);
        let run = fly(
            start,
            QuadTarget {
                position: p,
                yaw: 0.0,
            },
            20.0,
            0.02,
        );
        eprintln!("disturbed hover: {run:?}");
        let end = run.final_state.expect("flown");
        assert!((end.position - p).norm() < 0.005);
        assert!(run.last_unsettled_s < 10.0);
        assert!(!run.saturated);
    }

    /// A damaged rotor keeping 30 % of its thrust (k̂ known), the quadrotor told to stop from a
    /// fast descending translation at its tilt limit: braking asks the damaged rotor for more
    /// than its reach, and the collective must give before the attitude does.
    fn stop_on_a_damaged_rotor(k: f64) -> (f64, f64, State) {
        let v = vehicle();
        let mut start = State::at_rest(Vector3::new(0.0, 0.0, -25.0));
        start.velocity = Vector3::new(2.0, -0.7, 1.2);
        start.attitude = UnitQuaternion::from_euler_angles(-0.2, -0.45, 0.0);
        let mut plant = Plant::new(v.clone(), start, false);
        plant.set_thrust_fraction(3, k);
        let mut ctl = QuadController::new(&gains(), &v, PERIOD);
        let mut e = [1.0; 4];
        e[3] = k;
        ctl.set_effectiveness(e);
        ctl.stop(&start);
        let per = (PERIOD / PLANT_DT).round() as usize;
        let (mut cmd, mut max_tilt, mut max_late_tilt) = ([0.0; 4], 0.0f64, 0.0f64);
        for i in 0..(5.0 / PLANT_DT) as usize {
            if i % per == 0 {
                cmd = ctl
                    .step(
                        plant.state(),
                        &QuadTarget {
                            position: start.position,
                            yaw: f64::NAN,
                        },
                    )
                    .speeds;
            }
            plant.step(&cmd, PLANT_DT);
            max_tilt = max_tilt.max(plant.state().tilt());
            if i as f64 * PLANT_DT > 0.5 {
                max_late_tilt = max_late_tilt.max(plant.state().tilt());
            }
        }
        (
            max_tilt.to_degrees(),
            max_late_tilt.to_degrees(),
            *plant.state(),
        )
    }

    #[test]
    fn a_damaged_rotor_keeps_the_attitude_before_the_thrust() {
        for k in [0.3, 0.4] {
            let (tilt, late, end) = stop_on_a_damaged_rotor(k);
            eprintln!(
                "k {k}: max tilt {tilt:.1}°, after 0.5 s {late:.1}°, end {:?}",
                end.velocity
            );
            // It starts at 27° and the quadrotor limits itself to 30° (2° for the attitude
            // loop's overshoot). With the thrust kept first, k = 0.3 reached 39° here, and 48°
            // in 150 ms in campaign-partial.toml seed 5 run 5132.
            assert!(tilt < 32.0, "{tilt}");
            assert!(late < 30.0, "{late}");
            assert!(end.velocity.norm() < 0.3, "{:?}", end.velocity);
        }
    }

    #[test]
    fn ten_metre_step_respects_the_speed_limit() {
        let start = Vector3::new(0.0, 0.0, -5.0);
        let target = Vector3::new(10.0, 0.0, -5.0);
        let run = fly(
            State::at_rest(start),
            QuadTarget {
                position: target,
                yaw: 0.0,
            },
            15.0,
            0.1,
        );
        eprintln!("10 m step: {run:?}");
        assert!(run.peak_speed <= 3.1, "peak {}", run.peak_speed);
        assert!(run.peak_speed >= 2.9, "peak {}", run.peak_speed);
        assert!(
            run.last_unsettled_s < 8.0,
            "settled at {}",
            run.last_unsettled_s
        );
        assert!(!run.saturated);
        assert!(run.max_tilt <= gains().max_tilt_deg.to_radians() + 0.02);
    }

    #[test]
    fn diagonal_climb_respects_the_speed_limit() {
        let start = Vector3::new(0.0, 0.0, -2.0);
        let target = Vector3::new(-6.0, 8.0, -10.0);
        let run = fly(
            State::at_rest(start),
            QuadTarget {
                position: target,
                yaw: 1.0,
            },
            20.0,
            0.1,
        );
        eprintln!("diagonal climb: {run:?}");
        assert!(run.peak_speed <= 3.1, "peak {}", run.peak_speed);
        assert!(run.last_unsettled_s < 12.0);
        assert!(!run.saturated);
    }

    #[test]
    fn yaw_of_90_degrees_is_reached() {
        let p = Vector3::new(0.0, 0.0, -5.0);
        let yaw = 90f64.to_radians();
        let run = fly(
            State::at_rest(p),
            QuadTarget { position: p, yaw },
            2.5,
            0.05,
        );
        eprintln!("yaw 90 after 2.5 s: {run:?}");
        let end = run.final_state.expect("flown");
        let err = wrap(end.euler().z - yaw).abs();
        assert!(
            err < 1f64.to_radians(),
            "yaw error {} deg",
            err.to_degrees()
        );
        assert!(run.max_error < 0.05, "{}", run.max_error);
        assert!(!run.saturated);
    }

    #[test]
    fn yaw_takes_the_short_way_round() {
        let p = Vector3::new(0.0, 0.0, -5.0);
        let mut start = State::at_rest(p);
        start.attitude = UnitQuaternion::from_euler_angles(0.0, 0.0, 170f64.to_radians());
        let yaw = -170f64.to_radians();
        let v = vehicle();
        let mut ctl = QuadController::new(&gains(), &v, PERIOD);
        let out = ctl.step(&start, &QuadTarget { position: p, yaw });
        // One step turns the reference toward +180°, not back through 0.
        assert!(
            out.yaw_reference > 170f64.to_radians() || out.yaw_reference < -170f64.to_radians()
        );
    }

    #[test]
    fn non_finite_inputs_hold() {
        let v = vehicle();
        let mut ctl = QuadController::new(&gains(), &v, PERIOD);
        let p = Vector3::new(0.0, 0.0, -5.0);
        let good = ctl.step(
            &State::at_rest(p),
            &QuadTarget {
                position: p,
                yaw: 0.0,
            },
        );
        let mut bad = State::at_rest(p);
        bad.position.x = f64::NAN;
        let held = ctl.step(
            &bad,
            &QuadTarget {
                position: p,
                yaw: 0.0,
            },
        );
        assert!(held.invalid_state);
        assert_eq!(held.speeds, good.speeds);
        // A NaN target holds the reference.
        let nan = QuadTarget {
            position: Vector3::new(f64::NAN, 0.0, -5.0),
            yaw: f64::NAN,
        };
        let out = ctl.step(&State::at_rest(p), &nan);
        assert!(out.speeds.iter().all(|w| w.is_finite()));
        assert!((out.reference.position - p).norm() < 1e-9);
    }
}
