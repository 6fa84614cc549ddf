//! Rotor map (SPEC §2, chapter 2.3) and its inverse for the birotor pairs (SPEC §3).
//!
//! Motor 3 front (+x_b), 1 rear, 2 left (−y_b), 4 right. Index i holds motor i+1.
use super::motor::Motor;
use super::vehicle::Vehicle;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Which opposite pair keeps flying.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pair {
    /// Motors 1 and 3: pitch is controllable, the spin is positive.
    Pitch13,
    /// Motors 2 and 4: roll is controllable, the spin is negative.
    Roll24,
}

impl Pair {
    /// The pair left flying when `failed` has failed (its opposite is switched off).
    pub fn surviving(failed: Motor) -> Pair {
        match failed.number() {
            2 | 4 => Pair::Pitch13,
            _ => Pair::Roll24,
        }
    }

    /// The active pair: (the motor whose speed adds positive torque, the other).
    pub fn motors(self) -> (Motor, Motor) {
        let [m1, m2, m3, m4] = Motor::ALL;
        match self {
            Pair::Pitch13 => (m3, m1), // τθ = lρu(ω3² − ω1²)
            Pair::Roll24 => (m2, m4),  // τφ = lρu(ω2² − ω4²)
        }
    }

    pub fn is_active(self, motor: Motor) -> bool {
        let (a, b) = self.motors();
        motor == a || motor == b
    }

    /// Sign of the free yaw reaction torque, τψ = sign·(ρc/ρu)·u.
    pub fn spin_sign(self) -> f64 {
        match self {
            Pair::Pitch13 => 1.0,
            Pair::Roll24 => -1.0,
        }
    }

    /// Body axis of the controllable torque (0 = roll, 1 = pitch).
    pub fn axis(self) -> usize {
        match self {
            Pair::Pitch13 => 1,
            Pair::Roll24 => 0,
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Pair::Pitch13 => "1+3",
            Pair::Roll24 => "2+4",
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
    let (ru, rc, l) = (
        v.thrust_coefficient_n_s2,
        v.torque_coefficient_n_m_s2,
        v.arm_length_m,
    );
    let u = ru * (s[0] + s[1] + s[2] + s[3]);
    let tau = Vector3::new(
        l * ru * (s[1] - s[3]),
        l * ru * (s[2] - s[0]),
        rc * (s[0] - s[1] + s[2] - s[3]),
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

/// Rotor speeds that give thrust `u` and controllable torque `tau` with the pair (SPEC §3).
pub fn invert_pair(v: &Vehicle, pair: Pair, u: f64, tau: f64) -> PairSpeeds {
    let ru = v.thrust_coefficient_n_s2;
    let wmax2 = v.max_rotor_speed_rad_s * v.max_rotor_speed_rad_s;
    let d = tau / v.arm_length_m;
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
    let l = v.arm_length_m;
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
/// `thrust` ± `roll` or `pitch` + `YAW_SIGN[i]`·`yaw` (SPEC §2, the rotor map inverted).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadMix {
    /// u / (4ρu): every motor's share of the thrust.
    pub thrust: f64,
    /// τφ / (2lρu), τθ / (2lρu), τψ / (4ρc).
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
}

impl QuadMix {
    /// How each motor's squared speed moves with `yaw`: motors 1 and 3 add, 2 and 4 subtract.
    pub const YAW_SIGN: [f64; 4] = [1.0, -1.0, 1.0, -1.0];

    pub fn new(v: &Vehicle, u: f64, tau: &Vector3<f64>) -> Self {
        let (ru, rc, l) = (
            v.thrust_coefficient_n_s2,
            v.torque_coefficient_n_m_s2,
            v.arm_length_m,
        );
        // u = ru Σs; τφ = l ru (s2 − s4); τθ = l ru (s3 − s1); τψ = rc (s1 − s2 + s3 − s4).
        Self {
            thrust: u / (4.0 * ru),
            roll: tau.x / (2.0 * l * ru),
            pitch: tau.y / (2.0 * l * ru),
            yaw: tau.z / (4.0 * rc),
        }
    }

    /// The squared speeds without the yaw term.
    pub fn squared_without_yaw(&self) -> [f64; 4] {
        let (a, r, p) = (self.thrust, self.roll, self.pitch);
        [a - p, a + r, a + p, a - r]
    }

    /// The squared speeds (unclamped).
    pub fn squared(&self) -> [f64; 4] {
        let (a, r, p, y) = (self.thrust, self.roll, self.pitch, self.yaw);
        [a - p + y, a + r - y, a + p + y, a - r - y]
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
    let s = QuadMix::new(v, u, tau).squared();
    let wmax2 = max_squared_speed(v);
    let mut speeds = [0.0; 4];
    let mut saturated = false;
    for i in 0..4 {
        let c = if s[i].is_nan() {
            0.0
        } else {
            s[i].clamp(0.0, wmax2)
        };
        saturated |= c != s[i];
        speeds[i] = c.sqrt();
    }
    PairSpeeds { speeds, saturated }
}

#[cfg(test)]
mod allocation_tests {
    use super::*;

    fn vehicle() -> Vehicle {
        crate::config::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/pelican.toml"
        )))
        .expect("pelican.toml")
    }

    const LIMITS: CollectiveLimits = CollectiveLimits {
        floor_fraction: 0.3,
        ceiling_fraction: 1.6,
    };

    #[test]
    fn within_the_limits_it_is_the_plain_inverse() {
        let v = vehicle();
        let (p, u, tau) = allocate_pair(&v, Pair::Pitch13, 12.0, 0.4, &LIMITS);
        assert_eq!(p, invert_pair(&v, Pair::Pitch13, 12.0, 0.4));
        assert_eq!((u, tau), (12.0, 0.4));
        assert!(!p.saturated);
    }

    #[test]
    fn the_torque_comes_first_and_the_collective_gives() {
        let v = vehicle();
        let w = v.weight_n();
        // Full thrust asked with a large torque: the collective stops at the ceiling and the
        // torque is met in full (|τ|/l = 10 N ≤ 1.6 W = 19.6 N).
        let (p, u, tau) = allocate_pair(&v, Pair::Roll24, 3.0 * w, -2.1, &LIMITS);
        assert!((u - 1.6 * w).abs() < 1e-9, "{u}");
        assert_eq!(tau, -2.1);
        assert!(p.saturated);
        let (thrust, torque) = wrench(&v, &p.speeds, &[true; 4]);
        assert!((thrust - u).abs() < 1e-9 && (torque.x - tau).abs() < 1e-9);
        // A torque beyond what any collective allows is clipped to l·min(T_max, ceiling), and the
        // collective rises to carry it: one motor at zero.
        let (p, u, tau) = allocate_pair(&v, Pair::Pitch13, 0.5 * w, 10.0, &LIMITS);
        let tmax = v.thrust_coefficient_n_s2 * v.max_rotor_speed_rad_s.powi(2);
        let d = tmax.min(1.6 * w);
        assert!((tau - d * v.arm_length_m).abs() < 1e-9, "{tau}");
        assert!((u - d).abs() < 1e-9, "{u}");
        assert!(p.speeds[0] < 1e-6, "motor 1 off: {:?}", p.speeds);
        // Too little collective for lift: raised to the floor.
        let (_, u, _) = allocate_pair(&v, Pair::Pitch13, 0.0, 0.0, &LIMITS);
        assert!((u - 0.3 * w).abs() < 1e-9);
    }
}
