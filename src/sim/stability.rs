//! Linear stability of the spinning hover: the sampled closed loop (law at its rate, plant
//! integrated between samples) linearised about the exact spinning equilibrium, in a frame that
//! co-rotates with the nominal spin. The vehicle is axisymmetric (Ix = Iy, equal x/y drag), so in
//! that frame the one-period map is time-invariant and its eigenvalues decide stability.
use super::run::Sim;
use super::scenario::Scenario;
use crate::flight::law::LawKind;
use crate::flight::state::State;
use nalgebra::{DMatrix, DVector, UnitQuaternion, Vector3};

const N: usize = 14;

#[derive(Debug, Clone)]
pub struct Linearisation {
    pub spin_rad_s: f64,
    /// Eigenvalues of the one-period map, largest modulus first, the neutral yaw mode removed.
    pub eigenvalues: Vec<(f64, f64)>,
    /// Largest |λ| without the neutral yaw mode.
    pub spectral_radius: f64,
    /// ln|λ|/T of the dominant mode (1/s): positive grows.
    pub growth_rate_per_s: f64,
    /// Its frequency in the co-rotating frame (rad/s).
    pub frequency_rad_s: f64,
}

/// The steady spin of the pair with this vehicle: Fo_z·Ω = (ρc/ρu)·m·g, signed.
pub fn steady_spin(s: &Scenario) -> f64 {
    let v = &s.vehicle;
    s.pair().spin_sign() * v.torque_coefficient_n_m_s2 / v.thrust_coefficient_n_s2 * v.weight_n()
        / v.rotational_drag_n_m_s[2]
}

/// Linearise the hover of `s` (at its initial position, reference held there) for `law`.
pub fn linearise(s: &Scenario, law: LawKind) -> Linearisation {
    let spin = steady_spin(s);
    let t = s.rates.control_period_s();
    let p0 = Vector3::from(s.initial.position_m);
    let mut hover = s.clone();
    hover.reference = super::scenario::ReferenceConfig::Hold;
    hover.ground = false;
    hover.initial.velocity_m_s = [0.0; 3];
    hover.initial.attitude_deg = [0.0; 3];
    hover.initial.body_rates_rad_s = [0.0, 0.0, spin];
    let map = |z: &DVector<f64>| -> DVector<f64> {
        let mut sim = Sim::new(&hover, law);
        sim.plant.set_state(from_coords(z, &p0, spin, 0.0));
        // Start the law's filter at the perturbed state (steady: θd = 0, so y, ẏ are deviations).
        sim.law.attitude_loop().filter_mut().start_at(z[12], z[13]);
        sim.step();
        let (y, dy) = sim
            .law
            .attitude_loop()
            .filter()
            .state()
            .unwrap_or((0.0, 0.0));
        to_coords(sim.plant.state(), &p0, spin, spin * t, y, dy)
    };
    let h = 1e-6;
    let mut j = DMatrix::<f64>::zeros(N, N);
    for c in 0..N {
        let mut zp = DVector::<f64>::zeros(N);
        let mut zm = DVector::<f64>::zeros(N);
        zp[c] = h;
        zm[c] = -h;
        let col = (map(&zp) - map(&zm)) / (2.0 * h);
        j.set_column(c, &col);
    }
    let mut eig: Vec<(f64, f64)> = j
        .complex_eigenvalues()
        .iter()
        .map(|c| (c.re, c.im))
        .collect();
    eig.sort_by(|a, b| b.0.hypot(b.1).total_cmp(&a.0.hypot(a.1)));
    // The yaw offset is neutral (λ = 1): remove the eigenvalue closest to 1.
    if let Some(i) = eig
        .iter()
        .enumerate()
        .min_by(|a, b| ((a.1 .0 - 1.0).hypot(a.1 .1)).total_cmp(&(b.1 .0 - 1.0).hypot(b.1 .1)))
        .map(|(i, _)| i)
    {
        eig.remove(i);
    }
    let (re, im) = eig.first().copied().unwrap_or((0.0, 0.0));
    let r = re.hypot(im);
    Linearisation {
        spin_rad_s: spin,
        eigenvalues: eig,
        spectral_radius: r,
        growth_rate_per_s: r.ln() / t,
        frequency_rad_s: im.atan2(re).abs() / t,
    }
}

/// Coordinates: co-rotated position and velocity deviation, attitude deviation (rotation vector
/// of Rz(ψn)ᵀR), body-rate deviation, filter state.
fn to_coords(s: &State, p0: &Vector3<f64>, spin: f64, psi_n: f64, y: f64, dy: f64) -> DVector<f64> {
    let rz = UnitQuaternion::from_euler_angles(0.0, 0.0, psi_n);
    let dp = rz.inverse() * (s.position - p0);
    let dv = rz.inverse() * s.velocity;
    let da = (rz.inverse() * s.attitude).scaled_axis();
    let mut z = DVector::<f64>::zeros(N);
    for i in 0..3 {
        z[i] = dp[i];
        z[3 + i] = dv[i];
        z[6 + i] = da[i];
    }
    z[9] = s.body_rates.x;
    z[10] = s.body_rates.y;
    z[11] = s.body_rates.z - spin;
    z[12] = y;
    z[13] = dy;
    z
}

fn from_coords(z: &DVector<f64>, p0: &Vector3<f64>, spin: f64, psi_n: f64) -> State {
    let rz = UnitQuaternion::from_euler_angles(0.0, 0.0, psi_n);
    State {
        position: p0 + rz * Vector3::new(z[0], z[1], z[2]),
        velocity: rz * Vector3::new(z[3], z[4], z[5]),
        attitude: rz * UnitQuaternion::from_scaled_axis(Vector3::new(z[6], z[7], z[8])),
        body_rates: Vector3::new(z[9], z[10], spin + z[11]),
    }
}
