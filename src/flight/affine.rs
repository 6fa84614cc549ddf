//! The controllable Euler angle's acceleration as an affine function of the pair's one
//! controllable torque, `η̈ᵢ = a + b·τ`, from the drag-free model (SPEC §4.5). Solving it for τ is
//! the exact feedback linearisation; nothing is transcribed from the chapter's α terms.
use super::rotors::Pair;
use nalgebra::Vector3;

/// `(a, b)` for the pair's controllable angle (θ for 1+3, φ for 2+4), with the free yaw torque
/// `tau_psi` and the other body torque zero.
pub fn model(
    pair: Pair,
    inertia: &Vector3<f64>,
    euler: &Vector3<f64>,
    euler_rates: &Vector3<f64>,
    w: &Vector3<f64>,
    tau_psi: f64,
) -> (f64, f64) {
    let (ix, iy, iz) = (inertia.x, inertia.y, inertia.z);
    let (sf, cf) = euler.x.sin_cos();
    let (st, ct) = euler.y.sin_cos();
    let (dphi, dtheta, dpsi) = (euler_rates.x, euler_rates.y, euler_rates.z);
    // Gyroscopic parts of ω̇ = Ib⁻¹(τ − ω×Ibω), without the controllable torque.
    let gyro_x = -(iz - iy) * w.y * w.z / ix;
    let gyro_y = -(ix - iz) * w.x * w.z / iy;
    let dwz = (tau_psi - (iy - ix) * w.x * w.y) / iz;
    match pair {
        Pair::Pitch13 => {
            // θ̈ = cφ·ω̇y − sφ·ω̇z − cθ·φ̇·ψ̇
            let a = cf * gyro_y - sf * dwz - ct * dphi * dpsi;
            (a, cf / iy)
        }
        Pair::Roll24 => {
            // φ̈ = ω̇x + tθ(sφ·ω̇y + cφ·ω̇z) + φ̇·θ̇·tθ + θ̇·ψ̇/cθ
            let tt = st / ct;
            let a =
                gyro_x + tt * (sf * gyro_y + cf * dwz) + dphi * dtheta * tt + dtheta * dpsi / ct;
            (a, 1.0 / ix)
        }
    }
}
