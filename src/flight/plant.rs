//! Truth model (SPEC §2): rigid body with drag, rotor map, saturation, motor failures, flat ground.
//!
//! Fixed-step RK4 with the rotor command held over the step (zero-order hold). Optional realistic
//! effects, all off unless set (so the ideal runs stay bit-identical): motor dynamics (a lag with
//! separate rise and fall time constants and a rate limit), partial failures (a damaged propeller
//! keeping a fraction of its thrust), and wind acting through the drag on the air-relative velocity.
use super::rotors::wrench;
use super::state::State;
use super::vehicle::Vehicle;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MotorHealth {
    #[default]
    Ok,
    /// Motor stopped: no speed, no thrust, no torque.
    Off,
    /// Propeller gone: the motor spins at its command, but gives no thrust and no torque.
    PropLost,
}

/// A motor's speed behind its command: first order, rising and falling with their own time
/// constants, then rate-limited; always within [0, ω_max].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorDynamics {
    pub rise_time_constant_s: f64,
    pub fall_time_constant_s: f64,
    /// Largest |dω/dt| (rad/s²).
    pub max_acceleration_rad_s2: f64,
}

impl crate::config::Validate for MotorDynamics {
    fn validate(&self) -> Result<(), crate::config::KeyError> {
        crate::config::positive("rise_time_constant_s", self.rise_time_constant_s)?;
        crate::config::positive("fall_time_constant_s", self.fall_time_constant_s)?;
        crate::config::positive("max_acceleration_rad_s2", self.max_acceleration_rad_s2)
    }
}

impl MotorDynamics {
    /// The speed after `dt` from `omega` toward `target`.
    pub fn advance(&self, omega: f64, target: f64, dt: f64, omega_max: f64) -> f64 {
        self.step_factors(dt).advance(omega, target, omega_max)
    }

    /// The exact discretisation for a step of `dt` (computed once per step size).
    pub fn step_factors(&self, dt: f64) -> LagStep {
        LagStep {
            dt,
            rise: (-dt / self.rise_time_constant_s).exp(),
            fall: (-dt / self.fall_time_constant_s).exp(),
            max_change: self.max_acceleration_rad_s2 * dt,
        }
    }
}

/// A motor lag discretised for one step size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LagStep {
    pub dt: f64,
    rise: f64,
    fall: f64,
    max_change: f64,
}

impl LagStep {
    #[inline]
    pub fn advance(&self, omega: f64, target: f64, omega_max: f64) -> f64 {
        let a = if target > omega { self.rise } else { self.fall };
        let lagged = target + (omega - target) * a;
        let d = self.max_change;
        let w = (omega + (lagged - omega).clamp(-d, d)).clamp(0.0, omega_max);
        // A rotor spinning down toward 0 decays geometrically into the subnormals and sticks at
        // the smallest one (5e-324 · a rounds back to it): every later step then costs a
        // microcode assist. Below f64::MIN_POSITIVE (2.2e-308 rad/s) it is stopped: its thrust
        // (∝ ω²) underflows to exactly 0 either way.
        if w < f64::MIN_POSITIVE {
            0.0
        } else {
            w
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PlantCounters {
    /// Commands outside [0, ω_max] that were clamped.
    pub clamped: u64,
    /// NaN commands taken as 0.
    pub nan: u64,
}

#[derive(Debug, Clone)]
pub struct Plant {
    vehicle: Vehicle,
    inertia: Vector3<f64>,
    /// Translational drag over mass, per axis (the same quotients `deriv` used to form each call).
    drag_per_mass: Vector3<f64>,
    state: State,
    health: [MotorHealth; 4],
    /// Rotor speeds of the last step, after clamping and failures.
    speeds: [f64; 4],
    ground: bool,
    on_ground: bool,
    /// Vertical speed (NED, + down) at the last touchdown.
    touchdown_speed: Option<f64>,
    counters: PlantCounters,
    /// Motor dynamics; None: rotors at their command at once (the ideal plant).
    dynamics: Option<MotorDynamics>,
    /// `dynamics` discretised for the last step size.
    lag: Option<LagStep>,
    /// Fraction of its thrust (and reaction torque) each propeller still gives.
    thrust_fraction: [f64; 4],
    /// Air velocity (NED) the drag acts against.
    wind: Vector3<f64>,
    /// The state at the first ground contact, before the ground model touched it.
    first_contact: Option<State>,
}

#[derive(Clone, Copy)]
struct Deriv {
    dp: Vector3<f64>,
    dv: Vector3<f64>,
    dq: Quaternion<f64>,
    dw: Vector3<f64>,
}

impl Plant {
    pub fn new(vehicle: Vehicle, state: State, ground: bool) -> Self {
        let inertia = Vector3::from(vehicle.inertia_kg_m2);
        let fp = &vehicle.translational_drag_n_s_m;
        let m = vehicle.mass_kg;
        let drag_per_mass = Vector3::new(fp[0] / m, fp[1] / m, fp[2] / m);
        let on_ground = ground && state.position.z >= 0.0;
        Self {
            vehicle,
            inertia,
            drag_per_mass,
            state,
            health: [MotorHealth::Ok; 4],
            speeds: [0.0; 4],
            ground,
            on_ground,
            touchdown_speed: None,
            counters: PlantCounters::default(),
            dynamics: None,
            lag: None,
            thrust_fraction: [1.0; 4],
            wind: Vector3::zeros(),
            first_contact: None,
        }
    }

    /// Give the rotors their dynamics (None: instant).
    pub fn set_motor_dynamics(&mut self, d: Option<MotorDynamics>) {
        self.dynamics = d;
        self.lag = None;
    }
    /// Start the rotors at these speeds (with dynamics, where the lag starts from).
    pub fn set_rotor_speeds(&mut self, w: [f64; 4]) {
        self.speeds = w;
    }
    /// A damaged propeller keeps `k` ∈ [0, 1] of its thrust and reaction torque.
    pub fn set_thrust_fraction(&mut self, motor_index: usize, k: f64) {
        if let Some(slot) = self.thrust_fraction.get_mut(motor_index) {
            *slot = k.clamp(0.0, 1.0);
        }
    }
    pub fn thrust_fraction(&self) -> &[f64; 4] {
        &self.thrust_fraction
    }
    /// Air velocity (NED, m/s) from now on.
    pub fn set_wind(&mut self, w: Vector3<f64>) {
        self.wind = w;
    }
    /// The state at the first ground contact, as the vehicle arrived (before it was levelled).
    pub fn first_contact(&self) -> Option<&State> {
        self.first_contact.as_ref()
    }

    pub fn state(&self) -> &State {
        &self.state
    }
    pub fn set_state(&mut self, s: State) {
        self.state = s;
    }
    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }
    pub fn health(&self) -> &[MotorHealth; 4] {
        &self.health
    }
    pub fn set_health(&mut self, motor_index: usize, h: MotorHealth) {
        if let Some(slot) = self.health.get_mut(motor_index) {
            *slot = h;
        }
    }
    pub fn rotor_speeds(&self) -> &[f64; 4] {
        &self.speeds
    }
    pub fn on_ground(&self) -> bool {
        self.on_ground
    }
    pub fn touchdown_speed(&self) -> Option<f64> {
        self.touchdown_speed
    }
    pub fn counters(&self) -> PlantCounters {
        self.counters
    }

    /// Current a motor draws now, from the vehicle file's motor model.
    pub fn motor_current_a(&self, i: usize) -> f64 {
        match self.health[i] {
            MotorHealth::Ok if self.thrust_fraction[i] < 1.0 => {
                // Less blade, less load: the shaft power falls with the thrust fraction.
                let n = self.vehicle.esc.no_load_current_a;
                n + self.thrust_fraction[i] * (self.vehicle.expected_current_a(self.speeds[i]) - n)
            }
            MotorHealth::Ok => self.vehicle.expected_current_a(self.speeds[i]),
            MotorHealth::Off => 0.0,
            MotorHealth::PropLost => self.vehicle.esc.no_load_current_a,
        }
    }

    /// Advance by `dt` with rotor speed commands (rad/s) held.
    pub fn step(&mut self, command: &[f64; 4], dt: f64) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX, checked just above.
            unsafe { self.step_avx(command, dt) };
            return;
        }
        self.step_any(command, dt);
    }

    /// `step` compiled with AVX's three-operand instructions: the same IEEE operations in the
    /// same order (no FMA: Rust never contracts), so bit-identical, without the register copies
    /// that two-operand SSE needs (a third of the plant's instructions).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    fn step_avx(&mut self, command: &[f64; 4], dt: f64) {
        self.step_any(command, dt);
    }

    #[inline(always)]
    fn step_any(&mut self, command: &[f64; 4], dt: f64) {
        let wmax = self.vehicle.max_rotor_speed_rad_s;
        let mut thrusting = [false; 4];
        let lag = self.dynamics.map(|d| match self.lag {
            Some(l) if l.dt == dt => l,
            _ => d.step_factors(dt),
        });
        self.lag = lag;
        for i in 0..4 {
            let c = command[i];
            let w = if c.is_nan() {
                self.counters.nan += 1;
                0.0
            } else if !(0.0..=wmax).contains(&c) {
                self.counters.clamped += 1;
                c.clamp(0.0, wmax)
            } else {
                c
            };
            if let Some(l) = lag {
                // A stopped motor is no longer driven: it spins down, its propeller still lifting.
                let target = if self.health[i] == MotorHealth::Off {
                    0.0
                } else {
                    w
                };
                self.speeds[i] = l.advance(self.speeds[i], target, wmax);
                thrusting[i] = self.health[i] != MotorHealth::PropLost;
                continue;
            }
            self.speeds[i] = match self.health[i] {
                MotorHealth::Ok => {
                    thrusting[i] = true;
                    w
                }
                MotorHealth::Off => 0.0,
                MotorHealth::PropLost => w,
            };
        }
        let (u, tau) = if self.thrust_fraction.iter().all(|k| *k == 1.0) {
            wrench(&self.vehicle, &self.speeds, &thrusting)
        } else {
            // Thrust and reaction torque go with ω²: a fraction k is the speed scaled by √k.
            let eff = [0, 1, 2, 3].map(|i| self.speeds[i] * self.thrust_fraction[i].sqrt());
            wrench(&self.vehicle, &eff, &thrusting)
        };
        self.integrate(u, &tau, dt);
        if self.ground {
            self.contact(u);
        }
    }

    #[inline(always)]
    fn integrate(&mut self, u: f64, tau: &Vector3<f64>, dt: f64) {
        let s = &self.state;
        let (p0, v0, q0, w0) = (
            s.position,
            s.velocity,
            *s.attitude.quaternion(),
            s.body_rates,
        );
        // Thrust over mass, formed once per step (bit-identical to forming it in each stage).
        let u = u / self.vehicle.mass_kg;
        let k1 = self.deriv(&v0, &q0, &w0, u, tau);
        let h = 0.5 * dt;
        let k2 = self.deriv(
            &(v0 + k1.dv * h),
            &(q0 + k1.dq * h),
            &(w0 + k1.dw * h),
            u,
            tau,
        );
        let k3 = self.deriv(
            &(v0 + k2.dv * h),
            &(q0 + k2.dq * h),
            &(w0 + k2.dw * h),
            u,
            tau,
        );
        // The weighted sum k1 + 2·(k2 + k3) + k4, folded as each stage is known (the same
        // operations in the same order as writing it at the end, so bit-identical; it keeps
        // fewer stages alive, and fewer registers spilled).
        let m = Deriv {
            dp: k1.dp + (k2.dp + k3.dp) * 2.0,
            dv: k1.dv + (k2.dv + k3.dv) * 2.0,
            dq: k1.dq + (k2.dq + k3.dq) * 2.0,
            dw: k1.dw + (k2.dw + k3.dw) * 2.0,
        };
        let k4 = self.deriv(
            &(v0 + k3.dv * dt),
            &(q0 + k3.dq * dt),
            &(w0 + k3.dw * dt),
            u,
            tau,
        );
        let c = dt / 6.0;
        let s = &mut self.state;
        s.position = p0 + (m.dp + k4.dp) * c;
        s.velocity = v0 + (m.dv + k4.dv) * c;
        s.body_rates = w0 + (m.dw + k4.dw) * c;
        let q = q0 + (m.dq + k4.dq) * c;
        s.attitude = UnitQuaternion::new_normalize(q);
    }

    /// The state derivative at one RK4 stage; `u_m` is the thrust over the mass.
    #[inline(always)]
    fn deriv(
        &self,
        v: &Vector3<f64>,
        q: &Quaternion<f64>,
        w: &Vector3<f64>,
        u_m: f64,
        tau: &Vector3<f64>,
    ) -> Deriv {
        let (qw, qx, qy, qz) = (q.w, q.i, q.j, q.k);
        let n2 = qw * qw + qx * qx + qy * qy + qz * qz;
        // Third column of R(q), exact for a non-unit q.
        let re3 = Vector3::new(
            2.0 * (qx * qz + qw * qy),
            2.0 * (qy * qz - qw * qx),
            qw * qw - qx * qx - qy * qy + qz * qz,
        ) / n2;
        let fm = &self.drag_per_mass;
        // Drag acts on the velocity through the air (exactly v when there is no wind).
        let a = v - self.wind;
        let dv = Vector3::new(
            -u_m * re3.x - fm.x * a.x,
            -u_m * re3.y - fm.y * a.y,
            self.vehicle.gravity_m_s2 - u_m * re3.z - fm.z * a.z,
        );
        let dq = q * Quaternion::new(0.0, w.x, w.y, w.z) * 0.5;
        let i = &self.inertia;
        let iw = i.component_mul(w);
        let fo = &self.vehicle.rotational_drag_n_m_s;
        let dw = Vector3::new(
            (tau.x - (w.y * iw.z - w.z * iw.y) - fo[0] * w.x) / i.x,
            (tau.y - (w.z * iw.x - w.x * iw.z) - fo[1] * w.y) / i.y,
            (tau.z - (w.x * iw.y - w.y * iw.x) - fo[2] * w.z) / i.z,
        );
        Deriv { dp: *v, dv, dq, dw }
    }

    /// Flat ground at z = 0: no penetration; a vehicle whose thrust cannot lift it rests level.
    #[inline(always)]
    fn contact(&mut self, u: f64) {
        let s = &mut self.state;
        if s.position.z < 0.0 {
            self.on_ground = false;
            return;
        }
        if !self.on_ground {
            self.touchdown_speed = Some(s.velocity.z);
            if self.first_contact.is_none() {
                self.first_contact = Some(*s);
            }
        }
        self.on_ground = true;
        s.position.z = 0.0;
        if s.velocity.z > 0.0 {
            s.velocity.z = 0.0;
        }
        if u < self.vehicle.weight_n() {
            s.velocity = Vector3::zeros();
            s.body_rates = Vector3::zeros();
            let (_, _, yaw) = s.attitude.euler_angles();
            s.attitude = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pelican() -> Vehicle {
        Vehicle::pelican()
    }

    fn lag() -> MotorDynamics {
        MotorDynamics {
            rise_time_constant_s: 0.02,
            fall_time_constant_s: 0.04,
            max_acceleration_rad_s2: 1e9,
        }
    }

    #[test]
    fn a_step_through_the_motor_lag_follows_its_rise_and_fall_constants() {
        let mut p = Plant::new(
            pelican(),
            State::at_rest(Vector3::new(0.0, 0.0, -50.0)),
            false,
        );
        p.set_motor_dynamics(Some(lag()));
        p.set_rotor_speeds([300.0; 4]);
        // Up by 200 rad/s: after one rise time constant, 1 − e⁻¹ of the way (exact per step).
        for _ in 0..20 {
            p.step(&[500.0; 4], 1e-3);
        }
        let w = p.rotor_speeds()[0];
        let expect = 500.0 - 200.0 * (-1.0f64).exp();
        assert!((w - expect).abs() < 1e-9, "{w} vs {expect}");
        // Down: the fall constant, twice as slow.
        p.set_rotor_speeds([500.0; 4]);
        for _ in 0..40 {
            p.step(&[300.0; 4], 1e-3);
        }
        let w = p.rotor_speeds()[0];
        let expect = 300.0 + 200.0 * (-1.0f64).exp();
        assert!((w - expect).abs() < 1e-9, "{w} vs {expect}");
    }

    #[test]
    fn the_rate_limit_caps_the_acceleration() {
        let mut p = Plant::new(
            pelican(),
            State::at_rest(Vector3::new(0.0, 0.0, -50.0)),
            false,
        );
        p.set_motor_dynamics(Some(MotorDynamics {
            max_acceleration_rad_s2: 5000.0,
            ..lag()
        }));
        p.set_rotor_speeds([100.0; 4]);
        p.step(&[900.0; 4], 1e-3); // the lag alone would add 39 rad/s in 1 ms
        assert!((p.rotor_speeds()[1] - 105.0).abs() < 1e-9);
    }

    #[test]
    fn an_off_motor_with_dynamics_spins_down_and_still_lifts_while_it_turns() {
        let v = pelican();
        let mut p = Plant::new(
            v.clone(),
            State::at_rest(Vector3::new(0.0, 0.0, -50.0)),
            false,
        );
        p.set_motor_dynamics(Some(lag()));
        p.set_rotor_speeds([500.0; 4]);
        p.set_health(1, MotorHealth::Off);
        p.step(&[500.0; 4], 1e-3);
        let w = p.rotor_speeds()[1];
        assert!((w - 500.0 * (-0.001f64 / 0.04).exp()).abs() < 1e-9, "{w}");
        assert_eq!(p.motor_current_a(1), 0.0);
        // Its thrust is still in the wrench: the roll torque is ρu·l·(ω2² − ω4²) with ω2 < ω4.
        assert!(p.state().body_rates.x < 0.0);
    }

    #[test]
    fn a_partial_failure_keeps_k_of_the_thrust_torque_and_load_current() {
        let v = pelican();
        let k = 0.3;
        let w = 500.0;
        let start = State::at_rest(Vector3::new(0.0, 0.0, -50.0));
        let dt = 1e-4;
        let mut p = Plant::new(v.clone(), start, false);
        p.set_thrust_fraction(2, k);
        p.step(&[w; 4], dt);
        // Motor 3 (front, +x) gives k of its thrust: pitch torque ρu·l·ω²·(k − 1) about y, and a
        // yaw torque ρc·ω²·(k − 1) (motor 3 turns the same way as motor 1).
        let s = w * w;
        let q_dot = p.state().body_rates.y / dt;
        let expect =
            v.arm_length_m * v.thrust_coefficient_n_s2 * s * (k - 1.0) / v.inertia_kg_m2[1];
        assert!(
            (q_dot - expect).abs() < 1e-3 * expect.abs(),
            "{q_dot} vs {expect}"
        );
        let r_dot = p.state().body_rates.z / dt;
        let expect = v.torque_coefficient_n_m_s2 * s * (k - 1.0) / v.inertia_kg_m2[2];
        assert!(
            (r_dot - expect).abs() < 1e-3 * expect.abs(),
            "{r_dot} vs {expect}"
        );
        let n = v.esc.no_load_current_a;
        let i = p.motor_current_a(2);
        assert!((i - (n + k * (v.expected_current_a(w) - n))).abs() < 1e-12);
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn the_avx_step_is_the_portable_step_to_the_bit() {
        if !std::is_x86_feature_detected!("avx") {
            return;
        }
        let mut start = State::at_rest(Vector3::new(0.0, 0.0, -20.0));
        start.attitude = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0);
        start.body_rates = Vector3::new(0.5, -1.0, 7.0);
        let mut a = Plant::new(pelican(), start, true);
        a.set_motor_dynamics(Some(lag()));
        a.set_rotor_speeds([450.0; 4]);
        a.set_wind(Vector3::new(2.0, -1.0, 0.3));
        a.set_health(1, MotorHealth::Off);
        a.set_thrust_fraction(2, 0.6);
        let mut b = a.clone();
        for k in 0..5000 {
            let c = [600.0, 0.0, 300.0 + (k % 7) as f64 * 40.0, 520.0];
            // SAFETY: AVX checked above.
            unsafe { a.step_avx(&c, 1e-3) };
            b.step_any(&c, 1e-3);
        }
        let bits = |p: &Plant| {
            let s = p.state();
            let q = s.attitude.quaternion().coords;
            [
                s.position.as_slice(),
                s.velocity.as_slice(),
                q.as_slice(),
                s.body_rates.as_slice(),
                p.rotor_speeds().as_slice(),
            ]
            .concat()
            .iter()
            .map(|x| x.to_bits())
            .collect::<Vec<_>>()
        };
        assert_eq!(bits(&a), bits(&b));
        // It flew: a tumble, not a state at rest compared with itself.
        assert!(b.state().body_rates.norm() > 1.0, "{:?}", b.state());
    }

    #[test]
    fn the_first_contact_is_the_state_before_the_ground_levels_it() {
        let mut start = State::at_rest(Vector3::new(0.0, 0.0, -0.01));
        start.velocity = Vector3::new(0.5, 0.0, 2.0);
        start.attitude = UnitQuaternion::from_euler_angles(0.2, 0.0, 0.0);
        let mut p = Plant::new(pelican(), start, true);
        for _ in 0..20 {
            p.step(&[0.0; 4], 1e-3);
        }
        let c = p.first_contact().expect("contact");
        assert!(c.velocity.z > 2.0 && c.tilt() > 0.19, "{c:?}");
        assert_eq!(p.state().tilt(), 0.0);
    }
}
