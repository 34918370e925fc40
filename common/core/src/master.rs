//! The master's half of the control step (docs/spec/ASMADO.md, "Four-channel bilateral law (16),
//! one half per process"): its line of (16), its safe behaviour, and its end of the delay modes
//! whose two ends differ (the wave channel's port, the matched mode's delay-matched reference and
//! contact damping). `side.rs` and `coupling.rs` call these by the side's `Role`; what the master
//! process does outside the step is `master_side/`.

use crate::coupling::{clip, Gains, History, JointState, Pk};

/// Master half of (16), unsaturated: u(m) = (u_f(s) − k_p e_p − k_d ė_p) / k(m), with
/// e_p = x1(m) − x1(s): the slave's force fed back, minus PD on the error.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn half(kp: f64, kd: f64, k: f64, x1: f64, x2: f64, x1r: f64, x2r: f64, ufr: f64, gain: f64) -> f64 {
    let e = x1 - x1r;
    let ed = x2 - x2r;
    gain * (ufr - kp * e - kd * ed) / k
}

/// Safe mode: no force channel, local damping only; the operator's hand stays free.
#[inline(always)]
pub fn safe(damping: f64, x2: f64) -> f64 {
    -damping * x2
}

/// The master's end of the wave channel: τ = b ẋ − √(2b) v, the outgoing wave u = √(2b) ẋ − v
/// (power into the channel ẋ τ = (u² − v²)/2), the device feels −τ. The incoming wave is the
/// received integral's increment, not the wave sent beside it: the force then returns exactly
/// what the integral U = √(2b) x − V the slave gets has taken in (a wave and an integral computed
/// a sample apart let the channel make energy); after lost packets the increment carries the
/// whole gap's wave.
pub fn wave_end(g: &Gains, s: &JointState, local: &Pk, remote: &Pk, gain: f64, dt: f64)
                -> (JointState, f64, [f64; 3]) {
    let b = g.wave_impedance;
    let r = (2.0 * b).powf(0.5);
    let v_in = (remote.a1 - s.v_int) / dt;
    let tau = b * local.x2 - r * v_in;
    let w = r * local.x2 - v_in;
    let w_int = r * local.x1 - remote.a1;          // U = √(2b) x − V, drift-free
    let u = -gain * tau / g.force_coeff;
    let e = (local.x2 * tau) * dt;                  // energy into the channel this sample
    (JointState { w, w_int, v_int: remote.a1 + 0.0, ..*s }, u, [e, 0.0 * e, 0.0 * e])
}

/// The matched mode's reference: the master's OWN state of the sample the slave was answering
/// (its echo + 1), from its history, so the PD reacts to tracking error only, not to the
/// transport lag 2·v·d; and the cut-off factor of the force the master gets.
pub fn matched_reference(g: &Gains, h: &mut History, n: f64, joint: usize, local: &Pk, remote: &Pk)
                         -> (f64, f64, f64) {
    h.put(n, joint, local.x1, local.x2);
    let (x1, x2) = h.lookup(n, remote.a1 + 1.0, joint, local.x1, local.x2);
    (x1, x2, g.matched_master_cutoff_factor)
}

/// The matched mode's contact damping: in contact the slave's force would change by −K̂ per
/// degree the master moves, heard one round trip later; the low-frequency part of that
/// prediction, −K̂ · RTT · v_m, is a local damper (no delay in its loop), capped for the
/// discrete-time loop. Zero at zero delay (the measured round trip is then not used).
pub fn contact_damping(g: &Gains, f: f64, rtt: f64, x2: f64, dt: f64) -> f64 {
    let contact = clip(-f / g.matched_contact_force, 0.0, 1.0);
    let damp = clip(g.matched_env_stiffness * (rtt * dt), 0.0, g.matched_damping_max);
    if rtt > 1.5 { f - contact * damp * x2 } else { f }
}
