//! The controllable Euler angle's acceleration as an affine function of the pair's one
//! controllable torque, `θ̈ = a + b·τ`, from the drag-free model (SPEC §4.5). Solving it for τ is
//! the exact feedback linearisation; nothing is transcribed from the chapter's α terms. Written in
//! the pair frame (`rotors::PairFrame`), where the controllable angle is always the pitch θ.
use nalgebra::Vector3;

/// `(a, b)` for the pair frame's pitch θ, with the free yaw torque `tau_psi` and the roll torque
/// zero.
pub fn model(
    inertia: &Vector3<f64>,
    euler: &Vector3<f64>,
    euler_rates: &Vector3<f64>,
    w: &Vector3<f64>,
    tau_psi: f64,
) -> (f64, f64) {
    let (ix, iy, iz) = (inertia.x, inertia.y, inertia.z);
    let (sf, cf) = euler.x.sin_cos();
    let ct = euler.y.cos();
    let (dphi, dpsi) = (euler_rates.x, euler_rates.z);
    // Gyroscopic parts of ω̇ = Ib⁻¹(τ − ω×Ibω), without the controllable torque.
    let gyro_y = -(ix - iz) * w.x * w.z / iy;
    let dwz = (tau_psi - (iy - ix) * w.x * w.y) / iz;
    // θ̈ = cφ·ω̇y − sφ·ω̇z − cθ·φ̇·ψ̇
    let a = cf * gyro_y - sf * dwz - ct * dphi * dpsi;
    (a, cf / iy)
}
