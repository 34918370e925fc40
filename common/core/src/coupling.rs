//! One side's half of the bilateral coupling through its delay mode (the mode table and its
//! parameters are `common/control/coupling.py`'s; each role's end of the asymmetric modes is its
//! own module, `master.rs` and `slave.rs`): `plain` (the paper's (16)), `tdpa`, `wave`, `predict`, `filtered_tdpa` and `matched`
//! (docs/delay-modes.md). Each mode gives the three values it adds to the packet of sample n
//! (`aux`, from its state at n) and the unsaturated command from the local packet and the
//! newest received one (`command`), with three diagnostics (energy in, energy out,
//! dissipated). Per joint; the matched mode's history of the master's own states is one ring
//! over the joints, shared between successive states chunk by chunk (a write copies one chunk).

use std::sync::Arc;

use crate::side::{half, Role};
use crate::{master, slave};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Plain,
    Tdpa,
    Wave,
    Predict,
    FilteredTdpa,
    Matched,
}

impl Mode {
    pub const ALL: [Mode; 6] = [Mode::Plain, Mode::Tdpa, Mode::Wave, Mode::Predict, Mode::FilteredTdpa,
                                Mode::Matched];

    pub fn name(self) -> &'static str {
        match self {
            Mode::Plain => "plain",
            Mode::Tdpa => "tdpa",
            Mode::Wave => "wave",
            Mode::Predict => "predict",
            Mode::FilteredTdpa => "filtered_tdpa",
            Mode::Matched => "matched",
        }
    }

    pub fn from_name(name: &str) -> Option<Mode> {
        Mode::ALL.iter().copied().find(|m| m.name() == name)
    }
}

/// One joint's coupling parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gains {
    pub kp: f64,
    pub kd: f64,
    pub force_coeff: f64,              // k of (16), the nominal one
    pub assumed_delay_ms: f64,         // predict: one-way delay until the echo measures it
    pub wave_impedance: f64,           // wave: b
    pub predict_cutoff_factor: f64,    // predict: ω_c = factor / round trip
    pub predict_velocity_delay_s: f64,
    pub delay_smoothing_s: f64,        // time constant of the scheduled delay
    pub matched_master_cutoff_factor: f64,
    pub matched_slave_cutoff_factor: f64,
    pub matched_env_stiffness: f64,    // K̂ of the master's contact damping K̂·RTT
    pub matched_damping_max: f64,
    pub matched_contact_force: f64,    // force at which the prediction is fully on
}

pub const GAIN_NAMES: [&str; 13] = [
    "kp", "kd", "force_coeff", "assumed_delay_ms", "wave_impedance", "predict_cutoff_factor",
    "predict_velocity_delay_s", "delay_smoothing_s", "matched_master_cutoff_factor",
    "matched_slave_cutoff_factor", "matched_env_stiffness", "matched_damping_max",
    "matched_contact_force",
];

impl Gains {
    pub fn from_array(v: &[f64; 13]) -> Gains {
        Gains {
            kp: v[0], kd: v[1], force_coeff: v[2], assumed_delay_ms: v[3], wave_impedance: v[4],
            predict_cutoff_factor: v[5], predict_velocity_delay_s: v[6], delay_smoothing_s: v[7],
            matched_master_cutoff_factor: v[8], matched_slave_cutoff_factor: v[9],
            matched_env_stiffness: v[10], matched_damping_max: v[11], matched_contact_force: v[12],
        }
    }
}

/// The values of one packet: x1, x2, u_f and the mode's a0, a1, a2.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pk {
    pub x1: f64,
    pub x2: f64,
    pub u_f: f64,
    pub a0: f64,
    pub a1: f64,
    pub a2: f64,
}

/// One joint's mode state: every mode's fields (a mode uses its own).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointState {
    // tdpa (and the force channel of filtered_tdpa and matched)
    pub e_in: f64,  // energy into the channel this side sends force into (cumulative, sent)
    pub e_out: f64, // energy the received force channel asked to deliver here (cumulative)
    pub diss: f64,  // energy the passivity controller dissipated here (cumulative)
    // wave
    pub w: f64,     // outgoing wave of the previous sample
    pub w_int: f64, // its integral
    pub xsd: f64,   // slave: desired position from the wave integral
    pub mom: f64,   // slave: ∫τ_s dt
    pub v_int: f64, // master: the wave integral received in the previous sample
    // predict (and filtered_tdpa, matched)
    pub n: f64,     // own sample counter (sent)
    pub echo: f64,  // newest remote counter received (echoed back)
    pub f: f64,     // filtered received force
    pub rtt: f64,   // round trip the gains are scheduled on (samples): 2·dh + 1
    pub dh: f64,    // smoothed one-way delay (samples); −1 until the first echo
}

impl JointState {
    pub fn new() -> JointState {
        JointState { e_in: 0.0, e_out: 0.0, diss: 0.0, w: 0.0, w_int: 0.0, xsd: 0.0, mom: 0.0,
                     v_int: 0.0, n: 0.0, echo: -1.0, f: 0.0, rtt: 0.0, dh: -1.0 }
    }

    /// The Python state's values, in its fields' order (nested states flattened).
    pub fn values(&self, mode: Mode) -> Vec<f64> {
        let td = [self.e_in, self.e_out, self.diss];
        let pr = [self.n, self.echo, self.f, self.rtt, self.dh];
        match mode {
            Mode::Plain => vec![],
            Mode::Tdpa => td.to_vec(),
            Mode::Wave => vec![self.w, self.w_int, self.xsd, self.mom, self.v_int],
            Mode::Predict => pr.to_vec(),
            Mode::FilteredTdpa | Mode::Matched => pr.iter().chain(td.iter()).copied().collect(),
        }
    }
}

impl Default for JointState {
    fn default() -> Self {
        JointState::new()
    }
}

pub const CHUNK: usize = 32;

/// A ring of `size` samples of every joint's (x1, x2), indexed by sample counter, as chunks of
/// CHUNK samples shared between states: a write copies one chunk, not the ring.
#[derive(Clone, Debug, PartialEq)]
pub struct History {
    pub size: usize,
    joints: usize,
    chunks: Vec<Arc<Vec<[f64; 2]>>>, // CHUNK × joints each
}

impl History {
    pub fn new(size: usize, joints: usize) -> History {
        let zero = Arc::new(vec![[0.0, 0.0]; CHUNK * joints]);
        History { size, joints, chunks: vec![zero; size.div_ceil(CHUNK)] }
    }

    /// The ring index of a sample counter (Python's int(k) % size).
    fn index(&self, k: f64) -> usize {
        (k as i64).rem_euclid(self.size as i64) as usize
    }

    pub fn put(&mut self, n: f64, joint: usize, x1: f64, x2: f64) {
        let i = self.index(n);
        let c = Arc::make_mut(&mut self.chunks[i / CHUNK]);
        c[(i % CHUNK) * self.joints + joint] = [x1, x2];
    }

    pub fn get(&self, k: f64, joint: usize) -> [f64; 2] {
        let i = self.index(k);
        self.chunks[i / CHUNK][(i % CHUNK) * self.joints + joint]
    }

    /// Own (x1, x2) of sample k, with the ring already holding sample n: the current values for
    /// k ≥ n (or no echo yet), the oldest kept sample for k older than the ring.
    pub fn lookup(&self, n: f64, k: f64, joint: usize, x1_now: f64, x2_now: f64) -> (f64, f64) {
        let lo = n - (self.size - 1) as f64;
        let kk = if k < lo { lo } else if k > n { n } else { k };
        let [x1, x2] = self.get(kk, joint);
        if k >= n || k < 0.0 { (x1_now, x2_now) } else { (x1, x2) }
    }
}

/// The history's length for `history_ms` at period `dt`.
pub fn history_size(history_ms: f64, dt: f64) -> usize {
    ((history_ms * 1e-3 / dt).ceil() as i64 + 1).max(2) as usize
}

#[inline]
pub(crate) fn clip(x: f64, lo: f64, hi: f64) -> f64 {
    if x < lo { lo } else if x > hi { hi } else { x }
}

pub fn aux(mode: Mode, s: &JointState) -> [f64; 3] {
    match mode {
        Mode::Plain => [0.0, 0.0, 0.0],
        Mode::Tdpa => [s.e_in, 0.0, 0.0],
        Mode::Wave => [s.w, s.w_int, 0.0],
        Mode::Predict => [s.n, s.echo, 0.0],
        Mode::FilteredTdpa | Mode::Matched => [s.n, s.echo, s.e_in],
    }
}

/// TDPA's observer and controller at a force-receiving port: (applied force, new E_out, new D).
/// The deficit is measured before this sample's output and dissipated from it, never more than
/// the output itself; the force is scaled toward zero, never reversed.
pub fn passivity_controller(f_recv: f64, v: f64, e_in_recv: f64, e_out: f64, diss: f64, dt: f64)
                            -> (f64, f64, f64) {
    let p_out = f_recv * v;
    let out = if p_out > 0.0 { p_out * dt } else { 0.0 };
    let deficit = e_out - diss - e_in_recv;
    let d = clip(deficit, 0.0, out);
    let scale = if d > 0.0 { 1.0 - d / if out > 0.0 { out } else { 1.0 } } else { 1.0 };
    (f_recv * scale, e_out + out, diss + d)
}

/// The energy this side's force puts into its channel this sample.
#[inline]
fn energy_in(local: &Pk, remote: &Pk, dt: f64) -> f64 {
    let p_in = local.u_f * remote.x2;
    if p_in > 0.0 { p_in * dt } else { 0.0 }
}

/// The delay the gains are scheduled on: each sample's measurement `d` through a first-order
/// filter of time constant `delay_smoothing_s`, started at the first echoed measurement.
pub fn smoothed_delay(g: &Gains, dh: f64, d: f64, echoed: bool, dt: f64) -> f64 {
    let tau = if g.delay_smoothing_s > 1e-12 { g.delay_smoothing_s } else { 1e-12 };
    let k = 1.0 - (-dt / tau).exp();
    let new = if dh >= 0.0 { dh + k * (d - dh) } else { d };
    if echoed { new } else { dh }
}

/// One-way delay (samples) from the echo: round trip n − echo less the one sample the echo
/// spends in the remote's state; never negative.
pub fn measured_one_way_samples(n: f64, echo_of_own: f64) -> f64 {
    let d = 0.5 * (n - echo_of_own - 1.0);
    if d > 0.0 { d } else { 0.0 }
}

/// predict's bookkeeping and force filter with cut-off factor `cutoff`: the new (n, echo, f,
/// rtt, dh) and the weight of the remote velocity in the PD.
fn predict(g: &Gains, cutoff: f64, s: &JointState, remote: &Pk, dt: f64) -> (JointState, f64) {
    let echoed = remote.a1 >= 0.0;
    let dh = smoothed_delay(g, s.dh, measured_one_way_samples(s.n, remote.a1), echoed, dt);
    let d = if echoed { dh } else { g.assumed_delay_ms * 1e-3 / dt };
    let delayed = d > 0.25;
    let rtt_s = (2.0 * d + 1.0) * dt;
    // first-order low-pass, cut-off ω_c = c / RTT; exact pass-through at zero delay
    let a = 1.0 - (-cutoff * dt / rtt_s).exp();
    let f = if delayed { s.f + a * (remote.u_f - s.f) } else { remote.u_f };
    let wv = if delayed { 1.0 / (1.0 + rtt_s / g.predict_velocity_delay_s) } else { 1.0 };
    let new = JointState { n: s.n + 1.0, echo: remote.a0 + 0.0, f, rtt: 2.0 * d + 1.0, dh, ..*s };
    (new, wv)
}

/// The mode's unsaturated command of sample n: (new state, u, diagnostics).
#[allow(clippy::too_many_arguments)]
#[inline(always)] // in a joint loop (side.rs): no call, and plain's state is not copied
pub fn command(mode: Mode, role: Role, g: &Gains, s: &JointState, hist: &mut Option<History>, joint: usize,
               local: &Pk, remote: &Pk, gain: f64, dt: f64) -> (JointState, f64, [f64; 3]) {
    let law = |x1: f64, x2: f64, x1r: f64, x2r: f64, f: f64| {
        half(role, g.kp, g.kd, g.force_coeff, x1, x2, x1r, x2r, f, gain)
    };
    match mode {
        Mode::Plain => (*s, law(local.x1, local.x2, remote.x1, remote.x2, remote.u_f), [0.0; 3]),
        Mode::Tdpa => {
            let (f, e_out, diss) = passivity_controller(remote.u_f, local.x2, remote.a0, s.e_out, s.diss, dt);
            let e_in = s.e_in + energy_in(local, remote, dt);
            let u = law(local.x1, local.x2, remote.x1, remote.x2, f);
            (JointState { e_in, e_out, diss, ..*s }, u, [remote.a0, e_out, diss])
        }
        Mode::Wave => match role {
            // each end of the wave channel is its role's own
            Role::Master => master::wave_end(g, s, local, remote, gain, dt),
            Role::Slave => slave::wave_end(g, s, local, remote, gain, dt),
        },
        Mode::Predict => {
            let (new, wv) = predict(g, g.predict_cutoff_factor, s, remote, dt);
            let u = law(local.x1, local.x2, remote.x1, wv * remote.x2, new.f);
            let z = 0.0 * new.f;
            (new, u, [z, z, z])
        }
        Mode::FilteredTdpa => {
            // the filter is part of the channel: the energy that enters it is the unfiltered one
            let (pr, _) = predict(g, g.predict_cutoff_factor, s, remote, dt);
            let (f, e_out, diss) = passivity_controller(pr.f, local.x2, remote.a2, s.e_out, s.diss, dt);
            let e_in = s.e_in + energy_in(local, remote, dt);
            let d = 0.5 * (pr.rtt - 1.0);
            let wv = if d > 0.25 { 1.0 / (1.0 + pr.rtt * dt / g.predict_velocity_delay_s) } else { 1.0 };
            let u = law(local.x1, local.x2, remote.x1, wv * remote.x2, f);
            (JointState { e_in, e_out, diss, ..pr }, u, [remote.a2 + 0.0, e_out, diss])
        }
        Mode::Matched => {
            // each role chooses the own state its PD compares the received one with, and what
            // it adds to the received force; neither fades the remote velocity
            let (x1_ref, x2_ref, cutoff) = match role {
                Role::Master => {
                    let h = hist.as_mut().expect("matched mode keeps a history");
                    master::matched_reference(g, h, s.n, joint, local, remote)
                }
                Role::Slave => slave::matched_reference(g, local),
            };
            let (pr, _) = predict(g, cutoff, s, remote, dt);
            let (f, e_out, diss) = passivity_controller(pr.f, local.x2, remote.a2, s.e_out, s.diss, dt);
            let e_in = s.e_in + energy_in(local, remote, dt);
            let f = match role {
                Role::Master => master::contact_damping(g, f, pr.rtt, local.x2, dt),
                Role::Slave => f,
            };
            let u = law(x1_ref, x2_ref, remote.x1, remote.x2, f);
            (JointState { e_in, e_out, diss, ..pr }, u, [remote.a2 + 0.0, e_out, diss])
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gains() -> Gains {
        Gains { kp: 2.0, kd: 0.05, force_coeff: 1.0, assumed_delay_ms: 0.0, wave_impedance: 0.5,
                predict_cutoff_factor: 2.0, predict_velocity_delay_s: 0.004, delay_smoothing_s: 0.2,
                matched_master_cutoff_factor: 2.0, matched_slave_cutoff_factor: 2.0,
                matched_env_stiffness: 200.0, matched_damping_max: 3.0, matched_contact_force: 0.5 }
    }

    const DT: f64 = 0.001;

    #[test]
    fn at_zero_delay_every_force_mode_is_the_plain_law() {
        // co-located: the remote echoes the previous sample, so the measured delay is 0
        let g = gains();
        let local = Pk { x1: 0.3, x2: 1.0, u_f: 0.2, ..Pk::default() };
        for mode in [Mode::Tdpa, Mode::Predict, Mode::FilteredTdpa, Mode::Matched] {
            for role in [Role::Master, Role::Slave] {
                let mut s = JointState::new();
                let mut hist = Some(History::new(history_size(500.0, DT), 1));
                for n in 0..50 {
                    let remote = Pk { x1: 0.1, x2: 0.5, u_f: -0.4, a0: n as f64, a1: n as f64 - 1.0,
                                      a2: 1e9 };
                    let (ns, u, _) = command(mode, role, &g, &s, &mut hist, 0, &local, &remote, 1.0, DT);
                    let plain = half(role, 2.0, 0.05, 1.0, 0.3, 1.0, 0.1, 0.5, -0.4, 1.0);
                    assert!((u - plain).abs() < 1e-12, "{} {role:?} {n}: {u} vs {plain}", mode.name());
                    s = ns;
                }
            }
        }
    }

    #[test]
    fn the_passivity_controller_dissipates_a_deficit_and_never_reverses() {
        // the port asked out 2e-3 more than entered: this sample's output 1e-3 is all taken
        let (f, e_out, d) = passivity_controller(1.0, 1.0, 0.0, 2e-3, 0.0, DT);
        assert_eq!((f, e_out, d), (0.0, 3e-3, 1e-3));
        // no deficit: the force passes
        assert_eq!(passivity_controller(1.0, 1.0, 1.0, 0.0, 0.0, DT).0, 1.0);
    }

    #[test]
    fn the_history_answers_the_echoed_sample_and_clamps_to_its_oldest() {
        let mut h = History::new(4, 2);
        for n in 0..10 {
            h.put(n as f64, 1, 10.0 * n as f64, -(n as f64));
        }
        assert_eq!(h.lookup(9.0, 7.0, 1, 0.0, 0.0), (70.0, -7.0));
        assert_eq!(h.lookup(9.0, 2.0, 1, 0.0, 0.0), (60.0, -6.0));      // older than the ring
        assert_eq!(h.lookup(9.0, 9.0, 1, 5.0, 6.0), (5.0, 6.0));        // now
        assert_eq!(h.lookup(9.0, -1.0, 1, 5.0, 6.0), (5.0, 6.0));       // no echo yet
        let old = h.clone();
        h.put(10.0, 1, 1.0, 1.0);
        assert_eq!(old.get(6.0, 1), [60.0, -6.0]);                       // a state is immutable
        assert_eq!(h.get(10.0, 1), [1.0, 1.0]);
    }

    #[test]
    fn the_wave_ends_by_hand() {
        // b = 0.5, √(2b) = 1: master τ = b ẋ − v with v the received integral's increment / dt
        let g = gains();
        let s = JointState { v_int: 0.1, ..JointState::new() };
        let local = Pk { x1: 0.2, x2: 1.0, ..Pk::default() };
        let remote = Pk { a1: 0.3, ..Pk::default() };
        let (m, u, d) = command(Mode::Wave, Role::Master, &g, &s, &mut None, 0, &local, &remote, 1.0, DT);
        let tau = 0.5 - 0.2 / DT;
        assert!((u + tau).abs() < 1e-9 && (d[0] - tau * DT).abs() < 1e-12);
        assert!((m.w - (1.0 - 0.2 / DT)).abs() < 1e-9 && (m.w_int - (0.2 - 0.3)).abs() < 1e-15);
        assert_eq!(m.v_int, 0.3);
        // slave: x_sd = (√(2b) U − P)/b − τ dt / b with τ the PD toward it, solved together
        let (sl, u, _) = command(Mode::Wave, Role::Slave, &g, &JointState::new(), &mut None, 0,
                                 &Pk::default(), &Pk { a1: 0.1, ..Pk::default() }, 1.0, DT);
        let a = 0.1 / 0.5;
        assert!((sl.xsd - (a - u * DT / 0.5)).abs() < 1e-15);
        assert!((u - (2.0 * (sl.xsd) + 0.05 * (sl.xsd / DT))).abs() < 1e-9);
    }
}
