//! Recovery: from the failure state (tilted, tumbling about the axis the pair cannot torque, barely
//! spinning) into the chapter laws' basin (issue 9).
//!
//! The chapter's laws work in Euler angles and lean on the steady spin; right after a failure
//! neither holds. Recovery controls the *reduced attitude* — where the world's "up" lies in the
//! body, g = Rᵀ·(0, 0, −1), exact at any tilt — and the body rates with the one torque the pair
//! has, by a linear-quadratic regulator of the spinning body (after Mueller & D'Andrea's
//! primary-axis control), scheduled on the measured spin: with spin r the torque axis sweeps the
//! horizontal plane and the gyroscopic coupling (Iz − I)·r turns a rate about the controllable
//! axis into one about the other, which is what lets one torque arrest both. The collective holds
//! the vertical speed near a slow descent (altitude is given up while the tilt is large, never
//! gained), bounded so the spin it drives stays in the laws' range. The chapter's law takes over
//! once tilt, rates and spin are inside its basin (`Handover`).
use super::motor::Motor;
use super::rotors::{allocate_pair, CollectiveLimits, Pair, PairFrame, PairSpeeds};
use super::state::State;
use super::vehicle::Vehicle;
use crate::config::{in_range, non_negative, positive, positive_duration, KeyError, Validate};
use nalgebra::{SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

type M5 = SMatrix<f64, 5, 5>;
type V5 = SVector<f64, 5>;

/// When the chapter's law takes over (measured: README "Recovery").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Handover {
    /// Tilt of the thrust axis from the vertical.
    pub max_tilt_deg: f64,
    /// Norm of the body rates about x and y.
    pub max_rate_rad_s: f64,
    /// |spin| at least this (backstepping is stable from 3 rad/s).
    pub min_spin_rad_s: f64,
    /// All three held this long.
    pub hold_s: f64,
    /// And the vehicle climbing no faster than this (m/s up), when set: the landing plan's first
    /// leg is one 7th-order segment of at least `landing.min_duration_s`, and from a climb of v
    /// its reference rises on ≈ 0.7 s · v above the hand-over (0.35, 0.5, 0.73 m from 0.5, 0.7,
    /// 1 m/s over 3 s), so a climb the failure left is braked here, by the vertical-speed loop,
    /// before the plan starts.
    #[serde(default)]
    pub max_climb_m_s: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecoveryConfig {
    /// LQR weights: on each component of the reduced-attitude error, on each body rate (x, y),
    /// and on the torque command (N·m).
    pub tilt_weight: f64,
    pub rate_weight: f64,
    pub torque_weight: f64,
    /// The believed motor time constant (the torque lags the command by it).
    pub motor_time_constant_s: f64,
    /// Spins the gains are scheduled at: 0 to this, every `spin_step_rad_s`.
    pub spin_max_rad_s: f64,
    pub spin_step_rad_s: f64,
    /// Vertical speed held while recovering (NED, positive down: a slow descent) and its gain.
    pub descent_speed_m_s: f64,
    pub vertical_gain_1_s: f64,
    /// Integral gain on the vertical-speed error: the weight and thrust the model does not know
    /// (±15 % mass, ±10 % thrust in the campaign) would otherwise leave a climb or a sink.
    pub vertical_integral_1_s2: f64,
    /// The vertical-speed error the integral takes in is at least this (m/s, ≤ 0), when set: on
    /// the side that asks for more thrust, it learns the weight the model does not know slowly
    /// and the speed the failure left not at all. Unclipped, braking a 2 m/s descent winds it
    /// ≈ 0.3 g "heavier" in a second; that carries into the landing as weight, and a vehicle
    /// lighter than believed climbs into the ceiling. The other side stays whole: a light or
    /// strong plant (the ceiling's cases) needs its bias learnt fast, and a climb it brakes winds
    /// it the way that vehicle needs anyway.
    #[serde(default)]
    pub vertical_integral_min_error_m_s: Option<f64>,
    /// The thrust's vertical share is never taken as less than this (tilt beyond 60°: no attempt
    /// to hold altitude).
    pub min_cos_tilt: f64,
    /// Collective at least this (× weight) until the spin reaches `handover.min_spin_rad_s`.
    pub spin_up_fraction: f64,
    pub handover: Handover,
    /// Fly the landing plan with this controller too (primary-axis flight: the thrust axis is
    /// steered in the world frame, so a steady tilt against wind is a steady state of the
    /// spinning body), instead of handing over to the chapter's law. None: hand over.
    #[serde(default)]
    pub landing: Option<TrackingGains>,
}

/// The outer loop of primary-axis flight: acceleration from the plan's position and velocity
/// errors, steered through the thrust axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackingGains {
    /// Horizontal and vertical position gains (1/s²) and velocity gains (1/s).
    pub position_kp: [f64; 2],
    pub velocity_kd: [f64; 2],
    /// Horizontal integral gain (1/s³) against steady wind and mismatch, bounded to
    /// `max_integral_m_s2`.
    pub integral_ki: f64,
    pub max_integral_m_s2: f64,
    /// Largest commanded tilt of the thrust axis.
    pub max_tilt_deg: f64,
}

impl Validate for RecoveryConfig {
    fn validate(&self) -> Result<(), KeyError> {
        positive("tilt_weight", self.tilt_weight)?;
        non_negative("rate_weight", self.rate_weight)?;
        positive("torque_weight", self.torque_weight)?;
        positive_duration("motor_time_constant_s", self.motor_time_constant_s)?;
        positive("spin_max_rad_s", self.spin_max_rad_s)?;
        positive("spin_step_rad_s", self.spin_step_rad_s)?;
        if self.spin_max_rad_s / self.spin_step_rad_s > 1000.0 {
            return Err(KeyError::new(
                "spin_step_rad_s",
                "more than 1000 gain points",
            ));
        }
        crate::config::finite("descent_speed_m_s", &[self.descent_speed_m_s])?;
        positive("vertical_gain_1_s", self.vertical_gain_1_s)?;
        non_negative("vertical_integral_1_s2", self.vertical_integral_1_s2)?;
        if let Some(e) = self.vertical_integral_min_error_m_s {
            in_range("vertical_integral_min_error_m_s", e, -100.0, 0.0)?;
        }
        in_range("min_cos_tilt", self.min_cos_tilt, 0.05, 1.0)?;
        non_negative("spin_up_fraction", self.spin_up_fraction)?;
        let h = &self.handover;
        in_range("handover.max_tilt_deg", h.max_tilt_deg, 0.0, 89.0)?;
        positive("handover.max_rate_rad_s", h.max_rate_rad_s)?;
        non_negative("handover.min_spin_rad_s", h.min_spin_rad_s)?;
        crate::config::duration("handover.hold_s", h.hold_s)?;
        if let Some(c) = h.max_climb_m_s {
            crate::config::finite("handover.max_climb_m_s", &[c])?;
        }
        if let Some(t) = &self.landing {
            crate::config::all_non_negative("landing.position_kp", &t.position_kp)?;
            crate::config::all_non_negative("landing.velocity_kd", &t.velocity_kd)?;
            non_negative("landing.integral_ki", t.integral_ki)?;
            non_negative("landing.max_integral_m_s2", t.max_integral_m_s2)?;
            in_range("landing.max_tilt_deg", t.max_tilt_deg, 0.0, 60.0)?;
        }
        Ok(())
    }
}

/// What one recovery step computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecoveryOutput {
    pub speeds: PairSpeeds,
    pub thrust_n: f64,
    pub torque_n_m: f64,
    /// Inside the handover criteria long enough: the chapter's law may take over now.
    pub ready: bool,
}

/// The regulator's gains for one pair at spin k·step (signed along the pair's spin), for
/// [gx, gy, ωx, ωy, τ]. Computed once, where the supervisor is made: the Riccati iterations take
/// milliseconds, which the failure's control period cannot spare.
#[derive(Debug, Clone)]
pub struct GainSchedule {
    frame: PairFrame,
    step: f64,
    gains: Arc<[V5]>,
}

impl GainSchedule {
    pub fn new(cfg: &RecoveryConfig, vehicle: &Vehicle, pair: Pair, period_s: f64) -> Self {
        let frame = pair.frame(vehicle);
        let n = (cfg.spin_max_rad_s / cfg.spin_step_rad_s).ceil() as usize + 1;
        let gains: Vec<V5> = (0..n)
            .map(|k| {
                let r = frame.spin_sign() * k as f64 * cfg.spin_step_rad_s;
                lqr_gain(cfg, vehicle, &frame, r, period_s)
            })
            .collect();
        Self {
            frame,
            step: cfg.spin_step_rad_s,
            gains: gains.into(),
        }
    }

    pub fn pair(&self) -> Pair {
        self.frame.pair
    }

    /// The gain at the measured spin (its component along the pair's own spin sense), linear
    /// between the scheduled points.
    fn at(&self, spin: f64) -> V5 {
        let s = (spin * self.frame.spin_sign()).max(0.0) / self.step;
        let k = (s.floor() as usize).min(self.gains.len() - 1);
        let f = (s - k as f64).clamp(0.0, 1.0);
        match self.gains.get(k + 1) {
            Some(next) => self.gains[k] * (1.0 - f) + next * f,
            None => self.gains[k],
        }
    }
}

/// The scheduled regulator and its small state (the believed torque in effect).
#[derive(Debug, Clone)]
pub struct Recovery {
    frame: PairFrame,
    vehicle: Vehicle,
    cfg: RecoveryConfig,
    limits: CollectiveLimits,
    period_s: f64,
    gains: GainSchedule,
    torque: f64,
    inside_s: f64,
    /// Integral of the vertical-speed error (m/s² of command), bounded to ±0.3 g.
    vertical_i: f64,
    /// Integral of the horizontal position error in primary-axis flight (m/s² of command).
    horizontal_i: Vector3<f64>,
}

impl Recovery {
    pub fn new(
        cfg: &RecoveryConfig,
        limits: &CollectiveLimits,
        vehicle: &Vehicle,
        gains: &GainSchedule,
        period_s: f64,
    ) -> Self {
        Self {
            frame: gains.frame,
            vehicle: vehicle.clone(),
            cfg: *cfg,
            limits: *limits,
            period_s,
            gains: gains.clone(),
            torque: 0.0,
            inside_s: 0.0,
            vertical_i: 0.0,
            horizontal_i: Vector3::zeros(),
        }
    }

    pub fn pair(&self) -> Pair {
        self.frame.pair
    }

    /// Hold this vertical speed instead (NED, positive down): the safety monitor's descent.
    pub fn set_descent_speed(&mut self, speed_m_s: f64) {
        self.cfg.descent_speed_m_s = speed_m_s;
    }

    /// New primary-axis tracking gains, if this controller flies the landing (the integral
    /// carries on).
    pub fn set_landing_gains(&mut self, gains: TrackingGains) {
        if self.cfg.landing.is_some() {
            self.cfg.landing = Some(gains);
        }
    }

    /// Whether this controller also flies the landing plan (`landing` gains set).
    pub fn flies_landing(&self) -> bool {
        self.cfg.landing.is_some()
    }

    /// Level the thrust axis and hold the slow descent.
    pub fn step(&mut self, state: &State) -> RecoveryOutput {
        let v = &self.vehicle;
        let err = self.cfg.descent_speed_m_s - state.velocity.z;
        let bound = 0.3 * v.gravity_m_s2;
        let before = self.vertical_i;
        let taken = self
            .cfg
            .vertical_integral_min_error_m_s
            .map_or(err, |e| err.max(e));
        self.vertical_i = (self.vertical_i
            + self.cfg.vertical_integral_1_s2 * taken * self.period_s)
            .clamp(-bound, bound);
        let accel_down = self.cfg.vertical_gain_1_s * err + self.vertical_i;
        // Vertical drag helps a descent and hinders a climb.
        let drag = v.translational_drag_n_s_m[2] * state.velocity.z;
        let r = state.attitude.to_rotation_matrix();
        let up_b = r.transpose() * Vector3::new(0.0, 0.0, -1.0);
        let cos_tilt = (-up_b.z).max(self.cfg.min_cos_tilt);
        let u = (v.mass_kg * (v.gravity_m_s2 - accel_down) - drag) / cos_tilt;
        let out = self.steer(state, &Vector3::new(0.0, 0.0, -1.0), u);
        self.hold_wound_integral(before, u, out.thrust_n);
        out
    }

    /// Anti-windup (conditional integration): while the collective flown is not the one asked
    /// for — clipped at the allocation's ceiling or floor, or raised for the spin-up — the
    /// integral does not move the way that asks for more of the clipping (braking a climb at the
    /// floor, it would otherwise learn "lighter" from the climb, not from the weight). The
    /// windup of issue 10's descending failures happened with the collective unclipped (the
    /// drag feed-forward kept it near the weight); `vertical_integral_min_error_m_s` is what
    /// bounds that one.
    fn hold_wound_integral(&mut self, before: f64, asked_n: f64, flown_n: f64) {
        let tol = 1e-6 * self.vehicle.weight_n();
        let raised = flown_n > asked_n + tol;
        let lowered = flown_n < asked_n - tol;
        // A larger integral asks for more downward acceleration: less collective.
        if (raised && self.vertical_i > before) || (lowered && self.vertical_i < before) {
            self.vertical_i = before;
        }
    }

    /// Primary-axis flight along `reference`: the acceleration the plan needs, from the errors,
    /// becomes a thrust vector; its direction is the axis to steer, its length the collective.
    pub fn track(
        &mut self,
        state: &State,
        reference: &super::reference::Reference,
    ) -> RecoveryOutput {
        let Some(t) = self.cfg.landing else {
            return self.step(state);
        };
        let v = &self.vehicle;
        let ep = reference.position - state.position;
        let ev = reference.velocity - state.velocity;
        let dt = self.period_s;
        let mut a = reference.acceleration;
        for i in 0..3 {
            let (kp, kd) = if i < 2 {
                (t.position_kp[0], t.velocity_kd[0])
            } else {
                (t.position_kp[1], t.velocity_kd[1])
            };
            a[i] += kp * ep[i] + kd * ev[i];
        }
        for i in 0..2 {
            self.horizontal_i[i] = (self.horizontal_i[i] + t.integral_ki * ep[i] * dt)
                .clamp(-t.max_integral_m_s2, t.max_integral_m_s2);
            a[i] += self.horizontal_i[i];
        }
        // The vertical integral of recovery carries over (the same unknown weight), now on the
        // position error like the horizontal one.
        let bound = 0.3 * v.gravity_m_s2;
        let before = self.vertical_i;
        self.vertical_i = (self.vertical_i + t.integral_ki * ep.z * dt).clamp(-bound, bound);
        a.z += self.vertical_i;
        // Drag on the (ground) velocity is part of what the thrust must supply.
        let drag = Vector3::from(v.translational_drag_n_s_m).component_mul(&state.velocity);
        let mut thrust = (a - Vector3::new(0.0, 0.0, v.gravity_m_s2)) * v.mass_kg + drag;
        // Keep lift, and the axis within the tilt limit.
        let min_up = 0.3 * v.weight_n();
        thrust.z = thrust.z.min(-min_up);
        let h = thrust.xy().norm();
        let max_h = -thrust.z * t.max_tilt_deg.to_radians().tan();
        if h > max_h {
            let k = max_h / h;
            thrust.x *= k;
            thrust.y *= k;
        }
        let u = thrust.norm();
        let axis = thrust / u;
        // The collective that gives the wanted vertical force with the axis where it is now.
        let rm = state.attitude.to_rotation_matrix();
        let body_axis = rm * Vector3::new(0.0, 0.0, -1.0);
        let along = body_axis.dot(&axis).max(self.cfg.min_cos_tilt);
        let out = self.steer(state, &axis, u / along);
        self.hold_wound_integral(before, u / along, out.thrust_n);
        out
    }

    /// Regulate the body's thrust axis onto the world direction `axis` with collective `u`.
    fn steer(&mut self, state: &State, axis: &Vector3<f64>, u: f64) -> RecoveryOutput {
        let r = state.attitude.to_rotation_matrix();
        // The wanted axis seen from the body: level flight is (0, 0, −1).
        let d = r.transpose() * axis;
        let w = &state.body_rates;
        let x = V5::new(d.x, d.y, w.x, w.y, self.torque);
        let tau_cmd = -self.gains.at(w.z).dot(&x);
        let v = &self.vehicle;
        // Below the laws' spin the collective is raised to spin up sooner (the yaw torque is
        // (ρc/ρu)·u): the spin is what lets the pair's one torque reach the tumble.
        // Not while climbing, though: at the weight a climb the failure left goes on unbraked
        // through the spin-up (0.3-0.6 s), about 1 m from 2-3 m/s, the monitor's ceiling; the
        // climb is braked first, with the collective the vertical loop asks for.
        let spinning = w.z * self.frame.spin_sign() >= self.cfg.handover.min_spin_rad_s;
        let climbing = state.velocity.z < 0.0;
        let u = if spinning || climbing {
            u
        } else {
            u.max(self.cfg.spin_up_fraction * v.weight_n())
        };
        let (speeds, u, tau) = allocate_pair(v, self.frame.pair, u, tau_cmd, &self.limits);
        // The torque in effect follows the command through the motors' lag.
        let a = self.period_s / self.cfg.motor_time_constant_s;
        self.torque += (tau - self.torque) * a.min(1.0);
        let h = &self.cfg.handover;
        let inside = (-d.z).clamp(-1.0, 1.0).acos() <= h.max_tilt_deg.to_radians()
            && w.xy().norm() <= h.max_rate_rad_s
            && w.z * self.frame.spin_sign() >= h.min_spin_rad_s
            && h.max_climb_m_s.is_none_or(|c| -state.velocity.z <= c);
        self.inside_s = if inside {
            self.inside_s + self.period_s
        } else {
            0.0
        };
        RecoveryOutput {
            speeds,
            thrust_n: u,
            torque_n_m: tau,
            ready: inside && self.inside_s >= h.hold_s - 1e-9,
        }
    }

    /// The motors the recovery flies.
    pub fn motors(&self) -> (Motor, Motor) {
        self.frame.pair.motors()
    }
}

/// The discrete LQR gain of the spinning body linearised about level at spin `r`:
/// state [gx, gy, ωx, ωy, τ] with ġx = ωy·(−gz) + r·gy, ġy = −ωx·(−gz) − r·gx (gz ≈ −1), Euler's
/// equations with rotational drag, and the torque lagging its command by the motor time constant.
fn lqr_gain(cfg: &RecoveryConfig, v: &Vehicle, frame: &PairFrame, r: f64, dt: f64) -> V5 {
    let (ad, bd, q) = discounted_model(cfg, v, frame, r, dt);
    let rw = cfg.torque_weight;
    // The structure-preserving doubling algorithm (Chu, Fan & Lin 2005): H_k converges to the
    // Riccati solution quadratically, about 20 doublings where the plain iteration needs ~20,000
    // (the discounted unreachable mode contracts only by γ per step).
    let i5 = M5::identity();
    let (mut a, mut g, mut h) = (ad, bd * bd.transpose() / rw, q);
    for _ in 0..64 {
        let Some(w) = (i5 + g * h).try_inverse() else {
            break;
        };
        let aw = a * w;
        let g_next = g + aw * g * a.transpose();
        let h_next = h + a.transpose() * h * w * a;
        let change = (h_next - h).abs().max();
        a = aw * a;
        g = (g_next + g_next.transpose()) * 0.5;
        h = (h_next + h_next.transpose()) * 0.5;
        if change < 1e-12 * h.abs().max().max(1.0) {
            break;
        }
    }
    let pb = h * bd;
    (ad.transpose() * pb) / (rw + bd.dot(&pb))
}

/// The discrete model (Ad, Bd) that `lqr_gain` regulates, discounted, and its state weight Q.
fn discounted_model(
    cfg: &RecoveryConfig,
    v: &Vehicle,
    frame: &PairFrame,
    r: f64,
    dt: f64,
) -> (M5, V5, M5) {
    let [ix, iy, iz] = v.inertia_kg_m2;
    let [dx, dy, _] = v.rotational_drag_n_m_s;
    let tm = cfg.motor_time_constant_s;
    let mut a = SMatrix::<f64, 6, 6>::zeros();
    a[(0, 1)] = r;
    a[(0, 3)] = 1.0;
    a[(1, 0)] = -r;
    a[(1, 2)] = -1.0;
    a[(2, 2)] = -dx / ix;
    a[(2, 3)] = (iy - iz) * r / ix;
    a[(3, 2)] = (iz - ix) * r / iy;
    a[(3, 3)] = -dy / iy;
    // The pair's torque acts along its torque axis (on the "+", exactly x or y).
    let t = frame.torque_axis();
    a[(2, 4)] = t.x / ix;
    a[(3, 4)] = t.y / iy;
    a[(4, 4)] = -1.0 / tm;
    a[(4, 5)] = 1.0 / tm;
    // exp([[A, B], [0, 0]]·dt) = [[Ad, Bd], [0, 1]].
    let e = (a * dt).exp();
    let ad: M5 = e.fixed_view::<5, 5>(0, 0).into_owned();
    let bd: V5 = e.fixed_view::<5, 1>(0, 5).into_owned();
    let q = M5::from_diagonal(&V5::new(
        cfg.tilt_weight,
        cfg.tilt_weight,
        cfg.rate_weight,
        cfg.rate_weight,
        0.0,
    ));
    // Discounted slightly so that at zero spin, where the tumble axis cannot be reached, the
    // Riccati solution still exists (the unreachable mode is marginal).
    let gamma: f64 = 0.999;
    (ad * gamma.sqrt(), bd * gamma.sqrt(), q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::plant::Plant;
    use nalgebra::UnitQuaternion;

    fn vehicle() -> Vehicle {
        Vehicle::pelican()
    }

    /// `config/daemon.toml`'s recovery.
    fn cfg() -> RecoveryConfig {
        RecoveryConfig {
            tilt_weight: 100.0,
            rate_weight: 1.0,
            torque_weight: 4.0,
            motor_time_constant_s: 0.03,
            spin_max_rad_s: 16.0,
            spin_step_rad_s: 0.5,
            descent_speed_m_s: 0.5,
            vertical_gain_1_s: 2.0,
            vertical_integral_1_s2: 1.0,
            vertical_integral_min_error_m_s: None,
            min_cos_tilt: 0.5,
            spin_up_fraction: 1.0,
            handover: Handover {
                max_tilt_deg: 15.0,
                max_rate_rad_s: 1.0,
                min_spin_rad_s: 3.0,
                hold_s: 0.1,
                max_climb_m_s: None,
            },
            landing: None,
        }
    }

    fn limits() -> CollectiveLimits {
        CollectiveLimits {
            floor_fraction: 0.3,
            ceiling_fraction: 1.6,
        }
    }

    /// From a tumble about the axis the pair cannot torque (the state a detection 100 ms after
    /// losing motor 2 leaves), level within a few seconds on the ideal plant, spinning in range.
    #[test]
    fn arrests_the_tumble_it_cannot_torque() {
        let v = vehicle();
        for (failed, rates) in [
            (2u8, Vector3::new(-1.8, 0.0, 0.3)),
            (4, Vector3::new(1.8, 0.0, -0.3)),
            (1, Vector3::new(0.0, 1.8, 0.3)),
            (3, Vector3::new(0.0, -1.8, -0.3)),
        ] {
            let failed = Motor::new(failed).expect("motor");
            let pair = Pair::surviving(failed);
            let start = State {
                position: Vector3::new(0.0, 0.0, -20.0),
                velocity: Vector3::zeros(),
                attitude: UnitQuaternion::from_euler_angles(rates.x * 0.1, rates.y * 0.1, 0.0),
                body_rates: rates,
            };
            let mut plant = Plant::new(v.clone(), start, true);
            let gains = GainSchedule::new(&cfg(), &v, pair, 0.01);
            let mut rec = Recovery::new(&cfg(), &limits(), &v, &gains, 0.01);
            let mut max_tilt = 0.0f64;
            let mut ready_at = None;
            for k in 0..400 {
                let out = rec.step(plant.state());
                if out.ready && ready_at.is_none() {
                    ready_at = Some(k);
                }
                for _ in 0..10 {
                    plant.step(&out.speeds.speeds, 0.001);
                }
                max_tilt = max_tilt.max(plant.state().tilt());
            }
            let s = plant.state();
            assert!(ready_at.is_some(), "motor {failed}: never ready");
            assert!(
                s.tilt() < 10f64.to_radians(),
                "motor {failed}: tilt {}",
                s.tilt()
            );
            // Without recovery the tumble rate decays only through the rotational drag
            // (1.15 /s): 1.8 rad/s would leave ≈ 1.56 rad ≈ 90° of tilt.
            assert!(
                max_tilt < 60f64.to_radians(),
                "motor {failed}: max tilt {max_tilt}"
            );
            let spin = s.body_rates.z * pair.frame(&v).spin_sign();
            assert!((3.0..12.0).contains(&spin), "motor {failed}: spin {spin}");
        }
    }

    /// The plant of a mismatched campaign run: lighter and stronger than believed (the ceiling's
    /// cases in issue 10: mass factor 0.85, thrust factor 1.1).
    fn light(v: &Vehicle) -> Vehicle {
        let mut p = v.clone();
        p.mass_kg *= 0.85;
        p.thrust_coefficient_n_s2 *= 1.1;
        p
    }

    /// Fly `rec.step` from `start` on `plant_vehicle` for `s` seconds: the highest rise above the
    /// start (m), the fastest climb once the vertical speed first reached the held descent (m/s
    /// up), and the vertical integral then (m/s², positive: less collective).
    fn fly_vertical(
        rec: &mut Recovery,
        plant_vehicle: Vehicle,
        start: State,
        s: f64,
    ) -> (f64, f64, f64) {
        let mut plant = Plant::new(plant_vehicle, start, true);
        let (mut rise, mut climb_after) = (0.0f64, f64::NEG_INFINITY);
        let mut turned = false;
        let mut at_turn = f64::NAN;
        let v0 = start.velocity.z;
        for _ in 0..(s / 0.01) as usize {
            let out = rec.step(plant.state());
            for _ in 0..10 {
                plant.step(&out.speeds.speeds, 0.001);
            }
            let st = plant.state();
            rise = rise.max(start.position.z - st.position.z);
            let held = rec.cfg.descent_speed_m_s;
            if !turned && (st.velocity.z - held) * (v0 - held) <= 0.0 {
                turned = true;
                at_turn = rec.vertical_i;
            }
            if turned {
                climb_after = climb_after.max(-st.velocity.z);
            }
        }
        (rise, climb_after, at_turn)
    }

    /// A failure while climbing at 2.5 m/s on a plant 15 % light and 10 % strong: the climb is
    /// braked from the first tick. The pair's collective floor (0.3 of the believed weight) is
    /// 0.3·1.1/0.85 = 0.39 of the true weight, so the deceleration is at least 0.61 g (drag
    /// adds to it): the climb ends within 2.5²/(2·0.61·9.81) = 0.52 m, plus ≈ 0.08 m while the
    /// motors (30 ms) come down. The monitor's ceiling is 1 m. Holding the spin-up collective at
    /// the weight instead (1.29 of this plant's weight) would keep it climbing through the spin-up.
    #[test]
    fn an_inherited_climb_is_braked_within_the_ceiling() {
        let v = vehicle();
        let pair = Pair::surviving(Motor::new(2).expect("motor"));
        let start = State {
            position: Vector3::new(0.0, 0.0, -20.0),
            velocity: Vector3::new(0.0, 0.0, -2.5),
            attitude: UnitQuaternion::from_euler_angles(-0.05, 0.0, 0.0),
            body_rates: Vector3::new(-0.5, 0.0, 0.1),
        };
        let mut c = cfg();
        c.vertical_gain_1_s = 3.0;
        c.vertical_integral_1_s2 = 2.0;
        let gains = GainSchedule::new(&c, &v, pair, 0.01);
        let mut rec = Recovery::new(&c, &limits(), &v, &gains, 0.01);
        let (rise, _, _) = fly_vertical(&mut rec, light(&v), start, 3.0);
        assert!(rise < 0.7, "rose {rise} m");
    }

    /// A failure while descending at 2.2 m/s, tilted 23°, on a plant 3 % light, 8 % strong and
    /// with 30 % less drag (campaign seed 1, run 2525 of issue 10): braking the descent must not
    /// wind the integral into "heavier", which would carry into the landing as weight (the
    /// vehicle climbed out of it into the ceiling). With the integral's intake clipped at
    /// −0.5 m/s on that side, held at 2.2 m/s down for the 0.9 s that run took to brake, it loses
    /// at most 2 /s² · 0.5 m/s · 0.9 s = 0.9 m/s² (unclipped: 2 · 1.7 · 0.9 = 3.1, past the
    /// 0.3 g = 2.94 bound). Flown on the plant it brakes without a climb and learns the bias that
    /// holds 0.5 m/s down there (the weight, thrust and drag the model does not know).
    #[test]
    fn braking_a_descent_does_not_wind_the_integral_into_a_climb() {
        let v = vehicle();
        let mut plant_vehicle = v.clone();
        plant_vehicle.mass_kg *= 0.97;
        plant_vehicle.thrust_coefficient_n_s2 *= 1.08;
        for d in &mut plant_vehicle.translational_drag_n_s_m {
            *d *= 0.7;
        }
        let pair = Pair::surviving(Motor::new(2).expect("motor"));
        let start = State {
            position: Vector3::new(0.0, 0.0, -20.0),
            velocity: Vector3::new(0.0, 0.0, 2.2),
            attitude: UnitQuaternion::from_euler_angles(-0.4, 0.0, 0.0),
            body_rates: Vector3::new(-0.5, 0.0, 0.1),
        };
        let mut c = cfg();
        c.vertical_gain_1_s = 3.0;
        c.vertical_integral_1_s2 = 2.0;
        let held = |c: &RecoveryConfig| {
            let gains = GainSchedule::new(c, &v, pair, 0.01);
            let mut rec = Recovery::new(c, &limits(), &v, &gains, 0.01);
            for _ in 0..90 {
                rec.step(&start);
            }
            rec.vertical_i
        };
        let unclipped = held(&c);
        assert!(
            unclipped < -2.9,
            "unclipped: {unclipped} (the case this guards)"
        );
        c.vertical_integral_min_error_m_s = Some(-0.5);
        let clipped = held(&c);
        assert!((clipped + 0.9).abs() < 0.02, "clipped: {clipped}");

        let gains = GainSchedule::new(&c, &v, pair, 0.01);
        let mut rec = Recovery::new(&c, &limits(), &v, &gains, 0.01);
        let (_, climb, _) = fly_vertical(&mut rec, plant_vehicle.clone(), start, 5.0);
        assert!(climb < 0.0, "climbed at {climb} m/s after braking");
        // The bias b that holds 0.5 m/s down: thrust·k_p/k = m_p·g − d_p·0.5, with the believed
        // thrust m·(g − b) − d·0.5.
        let p = &plant_vehicle;
        let thrust = (p.mass_kg * p.gravity_m_s2 - p.translational_drag_n_s_m[2] * 0.5)
            / (p.thrust_coefficient_n_s2 / v.thrust_coefficient_n_s2);
        let want = v.gravity_m_s2 - (thrust + v.translational_drag_n_s_m[2] * 0.5) / v.mass_kg;
        assert!(
            (rec.vertical_i - want).abs() < 0.1,
            "integral {}, want {want}",
            rec.vertical_i
        );
    }

    /// The doubling gives the gain the plain Riccati iteration converges to.
    #[test]
    fn the_doubling_agrees_with_the_plain_riccati_iteration() {
        let v = vehicle();
        let c = cfg();
        for r in [0.0, 3.0, 7.0, 12.0] {
            let f = Pair::Motors13.frame(&v);
            let k = lqr_gain(&c, &v, &f, r, 0.01);
            // The same discrete model, iterated plainly to convergence.
            let (ad, bd, q) = discounted_model(&c, &v, &f, r, 0.01);
            let mut p = q;
            let mut plain = V5::zeros();
            for _ in 0..100_000 {
                let pb = p * bd;
                plain = (ad.transpose() * pb) / (c.torque_weight + bd.dot(&pb));
                p = q + ad.transpose() * p * ad - plain * pb.transpose() * ad;
            }
            let err = (k - plain).abs().max() / plain.abs().max();
            assert!(err < 1e-6, "spin {r}: {k:?} vs {plain:?}");
        }
    }
}
