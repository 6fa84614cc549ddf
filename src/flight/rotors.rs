//! Rotor map (SPEC §2, chapter 2.3) and its inverse for the birotor pairs (SPEC §3), as
//! functions of the vehicle's geometry (`flight::geometry`; the chapter's "+" by default: motor 3
//! front, 1 rear, 2 left, 4 right). Index i holds internal motor i+1.
use super::geometry::Geometry;
use super::motor::Motor;
use super::state::State;
use super::vehicle::Vehicle;
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Which opposite pair keeps flying (internal motors).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pair {
    /// Internal motors 1 and 3 (on the "+", pitch is controllable and the spin positive).
    Motors13,
    /// Internal motors 2 and 4 (on the "+", roll is controllable and the spin negative).
    Motors24,
}

impl Pair {
    /// The pair left flying when `failed` has failed (its opposite is switched off).
    pub fn surviving(failed: Motor) -> Pair {
        match failed.number() {
            2 | 4 => Pair::Motors13,
            _ => Pair::Motors24,
        }
    }

    /// The active pair: (the motor whose speed adds positive torque about the pair frame's y
    /// axis, the other). The pair frame's x axis points at the first.
    pub fn motors(self) -> (Motor, Motor) {
        let [m1, m2, m3, m4] = Motor::ALL;
        match self {
            Pair::Motors13 => (m3, m1), // "+": τθ = lρu(ω3² − ω1²)
            Pair::Motors24 => (m2, m4), // "+": τφ = lρu(ω2² − ω4²)
        }
    }

    pub fn is_active(self, motor: Motor) -> bool {
        let (a, b) = self.motors();
        motor == a || motor == b
    }

    /// Internal motor numbers.
    pub fn label(self) -> &'static str {
        match self {
            Pair::Motors13 => "1+3",
            Pair::Motors24 => "2+4",
        }
    }

    /// Where the pair sits on `vehicle`.
    pub fn frame(self, vehicle: &Vehicle) -> PairFrame {
        PairFrame::new(vehicle.geometry(), self)
    }
}

/// A pair on its vehicle: the **pair frame** is the body frame turned about z_b so that its x
/// axis points at the pair's positive motor. In it every pair is the chapter's 1+3 on the "+":
/// the one controllable torque is about y, and the laws are written for that case only.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairFrame {
    pub pair: Pair,
    /// (cos, sin) of the pair frame's x axis in the body frame (exact on the body axes).
    pub dir: [f64; 2],
    pub arm_m: f64,
    /// Sign of the pair's free yaw reaction torque, τψ = sign·(ρc/ρu)·u.
    spin: f64,
}

impl PairFrame {
    pub fn new(g: &Geometry, pair: Pair) -> Self {
        let r = g.rotor(pair.motors().0);
        PairFrame {
            pair,
            dir: r.dir,
            arm_m: r.arm_m,
            spin: r.spin.sign(),
        }
    }

    pub fn spin_sign(&self) -> f64 {
        self.spin
    }

    pub fn label(&self) -> &'static str {
        self.pair.label()
    }

    /// Body-frame direction of the controllable torque (the pair frame's y axis).
    pub fn torque_axis(&self) -> Vector3<f64> {
        Vector3::new(0.0 - self.dir[1], self.dir[0], 0.0)
    }

    /// The pair frame is the body frame (the chapter's 1+3 on the "+").
    pub fn is_body(&self) -> bool {
        self.dir == [1.0, 0.0]
    }

    /// A body-frame vector in the pair frame.
    pub fn vector_in(&self, v: &Vector3<f64>) -> Vector3<f64> {
        let [c, s] = self.dir;
        Vector3::new(c * v.x + s * v.y, c * v.y - s * v.x, v.z)
    }

    /// The state with the body frame replaced by the pair frame (position and velocity are
    /// world-frame and stay).
    pub fn state_in(&self, st: &State) -> State {
        if self.is_body() {
            return *st;
        }
        let [c, s] = self.dir;
        let angle = s.atan2(c);
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle);
        State {
            attitude: st.attitude * turn,
            body_rates: self.vector_in(&st.body_rates),
            ..*st
        }
    }
}

/// Thrust and body torques from rotor speeds, for the motors whose `thrusting` flag is set.
pub fn wrench(v: &Vehicle, speeds: &[f64; 4], thrusting: &[bool; 4]) -> (f64, Vector3<f64>) {
    let mut s = [0.0; 4];
    for i in 0..4 {
        if thrusting[i] {
            s[i] = speeds[i] * speeds[i];
        }
    }
    let (ru, rc) = (v.thrust_coefficient_n_s2, v.torque_coefficient_n_m_s2);
    let g = v.geometry();
    let u = ru * (s[0] + s[1] + s[2] + s[3]);
    // Each pair's torque is l·ρu·(s₊ − s₋) along its torque axis; on the "+" the axes are exact
    // unit vectors, so this is the chapter's map to the bit.
    let [a, b] = [Pair::Motors13, Pair::Motors24].map(|p| {
        let f = PairFrame::new(g, p);
        let (hi, lo) = p.motors();
        let t = f.arm_m * ru * (s[hi.index()] - s[lo.index()]);
        f.torque_axis() * t
    });
    let [y0, y1, y2, y3] = g.rotors.map(|r| r.spin.sign());
    let tau = Vector3::new(
        a.x + b.x,
        a.y + b.y,
        rc * (y0 * s[0] + y1 * s[1] + y2 * s[2] + y3 * s[3]),
    );
    (u, tau)
}

/// Result of inverting the pair's map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairSpeeds {
    pub speeds: [f64; 4],
    /// Whether either active motor's squared speed was clamped to [0, ω_max²].
    pub saturated: bool,
}

/// Rotor speeds that give thrust `u` and controllable torque `tau` (about the pair frame's y
/// axis) with the pair (SPEC §3).
pub fn invert_pair(v: &Vehicle, pair: Pair, u: f64, tau: f64) -> PairSpeeds {
    let ru = v.thrust_coefficient_n_s2;
    let wmax2 = v.max_rotor_speed_rad_s * v.max_rotor_speed_rad_s;
    let d = tau / pair.frame(v).arm_m;
    let plus = (u + d) / (2.0 * ru);
    let minus = (u - d) / (2.0 * ru);
    let clamp = |x: f64| -> (f64, bool) {
        if x.is_nan() || x < 0.0 {
            (0.0, true)
        } else if x > wmax2 {
            (wmax2, true)
        } else {
            (x, false)
        }
    };
    let (p, sp) = clamp(plus);
    let (m, sm) = clamp(minus);
    let (ip, im) = pair.motors();
    let mut speeds = [0.0; 4];
    speeds[ip.index()] = p.sqrt();
    speeds[im.index()] = m.sqrt();
    PairSpeeds {
        speeds,
        saturated: sp || sm,
    }
}

/// The collective a pair may fly, as fractions of the weight (issue 9): the floor keeps torque
/// authority and some lift, the ceiling keeps the spin it drives, (ρc/ρu)·u / Fo_z, in the laws'
/// stable range and the vehicle from climbing away when the law asks for more than it can use.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollectiveLimits {
    pub floor_fraction: f64,
    pub ceiling_fraction: f64,
}

impl crate::config::Validate for CollectiveLimits {
    fn validate(&self) -> Result<(), crate::config::KeyError> {
        crate::config::non_negative("floor_fraction", self.floor_fraction)?;
        crate::config::positive("ceiling_fraction", self.ceiling_fraction)?;
        if self.ceiling_fraction <= self.floor_fraction {
            return Err(crate::config::KeyError::new(
                "ceiling_fraction",
                "must be above floor_fraction",
            ));
        }
        Ok(())
    }
}

/// The pair's allocation with priorities: the controllable torque first (up to what any
/// admissible collective allows, |τ| ≤ l·min(T_max, ceiling)), then the collective, clipped into
/// [floor, ceiling] and into what both motors can give beside that torque. Returns the speeds and
/// the thrust and torque they give. Unclipped, it is exactly `invert_pair`.
pub fn allocate_pair(
    v: &Vehicle,
    pair: Pair,
    u: f64,
    tau: f64,
    limits: &CollectiveLimits,
) -> (PairSpeeds, f64, f64) {
    let l = pair.frame(v).arm_m;
    let tmax = v.thrust_coefficient_n_s2 * v.max_rotor_speed_rad_s * v.max_rotor_speed_rad_s;
    let w = v.weight_n();
    let ceiling = (limits.ceiling_fraction * w).min(2.0 * tmax);
    let floor = (limits.floor_fraction * w).min(ceiling);
    let u_in = if u.is_finite() { u } else { w };
    let tau_in = if tau.is_finite() { tau } else { 0.0 };
    // Differential thrust d = |τ|/l needs u ≥ d and u ≤ 2·T_max − d.
    let d_max = tmax.min(ceiling).min(2.0 * tmax - floor);
    let d = (tau_in.abs() / l).min(d_max);
    let tau_out = if d < tau_in.abs() / l {
        tau_in.signum() * d * l
    } else {
        tau_in
    };
    let u_out = u_in.clamp(floor.max(d), ceiling.min(2.0 * tmax - d));
    let mut p = invert_pair(v, pair, u_out, tau_out);
    p.saturated |= u_out != u || tau_out != tau;
    (p, u_out, tau_out)
}

/// The quadrotor mixer's terms for thrust `u` and torques `tau`: each motor's squared speed is
/// `thrust` ± its pair's differential term + `yaw_sign()[i]`·`yaw` (SPEC §2, the rotor map
/// inverted for the vehicle's geometry).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadMix {
    /// u / (4ρu): every motor's share of the thrust.
    pub thrust: f64,
    /// The torque along each pair's torque axis over 2lρu (on the "+": τθ and −τφ... see `new`).
    pub pair13: f64,
    pub pair24: f64,
    /// τψ / (4ρc).
    pub yaw: f64,
    /// The reaction-torque sign of each motor.
    spin: [f64; 4],
}

impl QuadMix {
    pub fn new(v: &Vehicle, u: f64, tau: &Vector3<f64>) -> Self {
        let (ru, rc) = (v.thrust_coefficient_n_s2, v.torque_coefficient_n_m_s2);
        let g = v.geometry();
        let (fa, fb) = (
            PairFrame::new(g, Pair::Motors13),
            PairFrame::new(g, Pair::Motors24),
        );
        // τ_xy = a·t13 + b·t24 for the pairs' torque axes t (2×2; exact on the "+", where
        // a = τθ and b = τφ).
        let (ta, tb) = (fa.torque_axis(), fb.torque_axis());
        let det = ta.x * tb.y - ta.y * tb.x;
        let a = (tau.x * tb.y - tau.y * tb.x) / det;
        let b = (ta.x * tau.y - ta.y * tau.x) / det;
        // Yaw: each motor adds ρc·spin·s; the pairs turn opposite ways.
        let spin = g.rotors.map(|r| r.spin.sign());
        Self {
            thrust: u / (4.0 * ru),
            pair13: a / (2.0 * fa.arm_m * ru),
            pair24: b / (2.0 * fb.arm_m * ru),
            yaw: tau.z / (4.0 * rc),
            spin,
        }
    }

    /// How each motor's squared speed moves with `yaw` (the chapter's: 1 and 3 add, 2 and 4
    /// subtract).
    pub fn yaw_sign(&self) -> [f64; 4] {
        self.spin
    }

    /// The squared speeds without the yaw term.
    pub fn squared_without_yaw(&self) -> [f64; 4] {
        let (t, a, b) = (self.thrust, self.pair13, self.pair24);
        [t - a, t + b, t + a, t - b]
    }

    /// The squared speeds (unclamped).
    pub fn squared(&self) -> [f64; 4] {
        let (t, a, b) = (self.thrust, self.pair13, self.pair24);
        let [y0, y1, y2, y3] = self.spin.map(|s| s * self.yaw);
        [t - a + y0, t + b + y1, t + a + y2, t - b + y3]
    }

    /// The yaw torque whose term is `y` (the inverse of `yaw`).
    pub fn yaw_torque(v: &Vehicle, y: f64) -> f64 {
        4.0 * v.torque_coefficient_n_m_s2 * y
    }
}

/// Largest squared rotor speed.
pub fn max_squared_speed(v: &Vehicle) -> f64 {
    v.max_rotor_speed_rad_s * v.max_rotor_speed_rad_s
}

/// Quadrotor mixer: rotor speeds for thrust and the three torques, clamped (used in nominal flight).
pub fn invert_quad(v: &Vehicle, u: f64, tau: &Vector3<f64>) -> PairSpeeds {
    invert_quad_effective(v, u, tau, &[1.0; 4])
}

/// The quadrotor mixer with each rotor's effectiveness (the fraction of its thrust and reaction
/// torque a damaged propeller keeps, issue 10): rotor i gives `effectiveness[i]`·ρ·ω², so it
/// turns at √(s_i / e_i) for the squared-speed share s_i a healthy rotor would need.
pub fn invert_quad_effective(
    v: &Vehicle,
    u: f64,
    tau: &Vector3<f64>,
    effectiveness: &[f64; 4],
) -> PairSpeeds {
    let s = QuadMix::new(v, u, tau).squared();
    let wmax2 = max_squared_speed(v);
    let mut speeds = [0.0; 4];
    let mut saturated = false;
    for i in 0..4 {
        let e = effectiveness[i];
        let need = if e == 1.0 { s[i] } else { s[i] / e };
        let c = if need.is_nan() {
            0.0
        } else {
            need.clamp(0.0, wmax2)
        };
        saturated |= c != need;
        speeds[i] = c.sqrt();
    }
    PairSpeeds { speeds, saturated }
}

#[cfg(test)]
mod allocation_tests {
    use super::*;

    fn vehicle() -> Vehicle {
        Vehicle::pelican()
    }

    const LIMITS: CollectiveLimits = CollectiveLimits {
        floor_fraction: 0.3,
        ceiling_fraction: 1.6,
    };

    #[test]
    fn within_the_limits_it_is_the_plain_inverse() {
        let v = vehicle();
        let (p, u, tau) = allocate_pair(&v, Pair::Motors13, 12.0, 0.4, &LIMITS);
        assert_eq!(p, invert_pair(&v, Pair::Motors13, 12.0, 0.4));
        assert_eq!((u, tau), (12.0, 0.4));
        assert!(!p.saturated);
    }

    #[test]
    fn the_torque_comes_first_and_the_collective_gives() {
        let v = vehicle();
        let w = v.weight_n();
        // Full thrust asked with a large torque: the collective stops at the ceiling and the
        // torque is met in full (|τ|/l = 10 N ≤ 1.6 W = 19.6 N).
        let (p, u, tau) = allocate_pair(&v, Pair::Motors24, 3.0 * w, -2.1, &LIMITS);
        assert!((u - 1.6 * w).abs() < 1e-9, "{u}");
        assert_eq!(tau, -2.1);
        assert!(p.saturated);
        let (thrust, torque) = wrench(&v, &p.speeds, &[true; 4]);
        assert!((thrust - u).abs() < 1e-9 && (torque.x - tau).abs() < 1e-9);
        // A torque beyond what any collective allows is clipped to l·min(T_max, ceiling), and the
        // collective rises to carry it: one motor at zero.
        let (p, u, tau) = allocate_pair(&v, Pair::Motors13, 0.5 * w, 10.0, &LIMITS);
        let tmax = v.thrust_coefficient_n_s2 * v.max_rotor_speed_rad_s.powi(2);
        let d = tmax.min(1.6 * w);
        assert!((tau - d * v.arm_length_m).abs() < 1e-9, "{tau}");
        assert!((u - d).abs() < 1e-9, "{u}");
        assert!(p.speeds[0] < 1e-6, "motor 1 off: {:?}", p.speeds);
        // Too little collective for lift: raised to the floor.
        let (_, u, _) = allocate_pair(&v, Pair::Motors13, 0.0, 0.0, &LIMITS);
        assert!((u - 0.3 * w).abs() < 1e-9);
    }
}
