//! Truth model (SPEC §2): rigid body with drag, rotor map, saturation, motor failures, flat ground.
//!
//! Fixed-step RK4 with the rotor command held over the step (zero-order hold).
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
    state: State,
    health: [MotorHealth; 4],
    /// Rotor speeds of the last step, after clamping and failures.
    speeds: [f64; 4],
    ground: bool,
    on_ground: bool,
    /// Vertical speed (NED, + down) at the last touchdown.
    touchdown_speed: Option<f64>,
    counters: PlantCounters,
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
        let on_ground = ground && state.position.z >= 0.0;
        Self {
            vehicle,
            inertia,
            state,
            health: [MotorHealth::Ok; 4],
            speeds: [0.0; 4],
            ground,
            on_ground,
            touchdown_speed: None,
            counters: PlantCounters::default(),
        }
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
            MotorHealth::Ok => self.vehicle.expected_current_a(self.speeds[i]),
            MotorHealth::Off => 0.0,
            MotorHealth::PropLost => self.vehicle.esc.no_load_current_a,
        }
    }

    /// Advance by `dt` with rotor speed commands (rad/s) held.
    pub fn step(&mut self, command: &[f64; 4], dt: f64) {
        let wmax = self.vehicle.max_rotor_speed_rad_s;
        let mut thrusting = [false; 4];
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
            self.speeds[i] = match self.health[i] {
                MotorHealth::Ok => {
                    thrusting[i] = true;
                    w
                }
                MotorHealth::Off => 0.0,
                MotorHealth::PropLost => w,
            };
        }
        let (u, tau) = wrench(&self.vehicle, &self.speeds, &thrusting);
        self.integrate(u, &tau, dt);
        if self.ground {
            self.contact(u);
        }
    }

    fn integrate(&mut self, u: f64, tau: &Vector3<f64>, dt: f64) {
        let s = &self.state;
        let (p0, v0, q0, w0) = (
            s.position,
            s.velocity,
            *s.attitude.quaternion(),
            s.body_rates,
        );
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
        let k4 = self.deriv(
            &(v0 + k3.dv * dt),
            &(q0 + k3.dq * dt),
            &(w0 + k3.dw * dt),
            u,
            tau,
        );
        let c = dt / 6.0;
        let s = &mut self.state;
        s.position = p0 + (k1.dp + (k2.dp + k3.dp) * 2.0 + k4.dp) * c;
        s.velocity = v0 + (k1.dv + (k2.dv + k3.dv) * 2.0 + k4.dv) * c;
        s.body_rates = w0 + (k1.dw + (k2.dw + k3.dw) * 2.0 + k4.dw) * c;
        let q = q0 + (k1.dq + (k2.dq + k3.dq) * 2.0 + k4.dq) * c;
        s.attitude = UnitQuaternion::new_normalize(q);
    }

    fn deriv(
        &self,
        v: &Vector3<f64>,
        q: &Quaternion<f64>,
        w: &Vector3<f64>,
        u: f64,
        tau: &Vector3<f64>,
    ) -> Deriv {
        let veh = &self.vehicle;
        let m = veh.mass_kg;
        let (qw, qx, qy, qz) = (q.w, q.i, q.j, q.k);
        let n2 = qw * qw + qx * qx + qy * qy + qz * qz;
        // Third column of R(q), exact for a non-unit q.
        let re3 = Vector3::new(
            2.0 * (qx * qz + qw * qy),
            2.0 * (qy * qz - qw * qx),
            qw * qw - qx * qx - qy * qy + qz * qz,
        ) / n2;
        let fp = &veh.translational_drag_n_s_m;
        let dv = Vector3::new(
            -(u / m) * re3.x - fp[0] / m * v.x,
            -(u / m) * re3.y - fp[1] / m * v.y,
            veh.gravity_m_s2 - (u / m) * re3.z - fp[2] / m * v.z,
        );
        let dq = q * Quaternion::new(0.0, w.x, w.y, w.z) * 0.5;
        let i = &self.inertia;
        let iw = i.component_mul(w);
        let fo = &veh.rotational_drag_n_m_s;
        let dw = Vector3::new(
            (tau.x - (w.y * iw.z - w.z * iw.y) - fo[0] * w.x) / i.x,
            (tau.y - (w.z * iw.x - w.x * iw.z) - fo[1] * w.y) / i.y,
            (tau.z - (w.x * iw.y - w.y * iw.x) - fo[2] * w.z) / i.z,
        );
        Deriv { dp: *v, dv, dq, dw }
    }

    /// Flat ground at z = 0: no penetration; a vehicle whose thrust cannot lift it rests level.
    fn contact(&mut self, u: f64) {
        let s = &mut self.state;
        if s.position.z < 0.0 {
            self.on_ground = false;
            return;
        }
        if !self.on_ground {
            self.touchdown_speed = Some(s.velocity.z);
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
