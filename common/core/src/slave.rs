//! The slave's half of the control step (docs/spec/ASMADO.md, "Four-channel bilateral law (16),
//! one half per process"): its line of (16), its safe behaviour, and its end of the delay modes
//! whose two ends differ (the wave channel's port, the matched mode's reference). `side.rs` and
//! `coupling.rs` call these by the side's `Role`; what the slave process does outside the step
//! is `slave_side/`.

use crate::coupling::{Gains, JointState, Pk};

/// Slave half of (16), unsaturated: u(s) = (u_f(m) + k_p e_p + k_d ė_p) / k(s), with
/// e_p = x1(m) − x1(s) (the sign the spec settles): the operator's force fed forward, plus PD
/// toward the master.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn half(kp: f64, kd: f64, k: f64, x1: f64, x2: f64, x1r: f64, x2r: f64, ufr: f64, gain: f64) -> f64 {
    let e = x1r - x1;
    let ed = x2r - x2;
    gain * (ufr + kp * e + kd * ed) / k
}

/// Safe mode: hold the position it had when the link went, with damping.
#[inline(always)]
pub fn safe(damping: f64, stiffness: f64, x1: f64, x2: f64, hold_x: f64) -> f64 {
    stiffness * (hold_x - x1) - damping * x2
}

/// The slave's end of the wave channel: ẋ_d = (√(2b) u − τ)/b, the outgoing wave
/// v = (b ẋ_d − τ)/√(2b) (power out of the channel ẋ_d τ = (u² − v²)/2). The desired position
/// comes from the wave integral, so lost packets cause no drift: x_sd = (√(2b) U − P)/b with
/// P = ∫τ including this sample's τ, which depends on x_sd through the PD, solved together
/// (implicit), so the port's integrals are exactly the port equations' and the slave end of the
/// channel is passive in discrete time too.
pub fn wave_end(g: &Gains, s: &JointState, local: &Pk, remote: &Pk, gain: f64, dt: f64)
                -> (JointState, f64, [f64; 3]) {
    let b = g.wave_impedance;
    let r = (2.0 * b).powf(0.5);
    let a = (r * remote.a1 - s.mom) / b;
    let tau = (g.kp * (a - local.x1) + g.kd * ((a - s.xsd) / dt - local.x2))
        / (1.0 + (g.kp * dt + g.kd) / b);
    let xsd = a - tau * dt / b;
    let xsd_dot = (xsd - s.xsd) / dt;
    let xd = (r * remote.a0 - tau) / b;
    let w = (b * xd - tau) / r;
    let w_int = r * xsd - remote.a1;
    let u = gain * tau / g.force_coeff;
    let e = (xsd_dot * tau) * dt;                   // energy out of the channel this sample
    (JointState { w, w_int, xsd, mom: s.mom + tau * dt, ..*s }, u, [0.0 * e, e, 0.0 * e])
}

/// The matched mode's reference: the slave's PD is (16)'s, the received master state against its
/// own state now; and the cut-off factor of the force the slave gets. (The slave adds nothing to
/// the received force.)
pub fn matched_reference(g: &Gains, local: &Pk) -> (f64, f64, f64) {
    (local.x1, local.x2, g.matched_slave_cutoff_factor)
}
