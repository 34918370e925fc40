//! One side's whole control step (`common/control/side.py`'s `side_step` calls it), for every
//! configuration: every delay mode (`coupling.rs`), every state estimate (`state_estimate.rs`),
//! and a coupled arm's modelled load as an input (`Load`). In the spec's step
//! order: the estimator output from its state at n (first run over the deadlines the loop
//! missed, `catch_up`), the role's half of (16) blended with its safe behaviour by the
//! supervisor's coupling gain, saturation, and the estimator update with the *applied* command.
//! What differs between the roles is each role's own module (`master.rs`, `slave.rs`); this one
//! holds the step both share and chooses by `Role`.
//!
//! N joints share one supervisor (one message carries them all); every other value is a
//! column (one value for all joints, or one per joint).

use crate::coupling::{self as cp, History, JointState, Mode, Pk};
use crate::estimators::{self as est, at, Kind, Output, StateVec};
use crate::state_estimate as se;
use crate::{master, slave};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Master,
    Slave,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    Waiting = 0, // the other side not heard yet: safe behaviour
    Ramp = 1,    // fresh remote data: the coupling gain rises to 1 over ramp_s
    Coupled = 2, // the law alone
    Safe = 3,    // the remote state is older than timeout_s
}

impl Phase {
    pub fn from_index(i: u8) -> Option<Phase> {
        [Phase::Waiting, Phase::Ramp, Phase::Coupled, Phase::Safe].get(i as usize).copied()
    }

    fn safe(self) -> bool {
        matches!(self, Phase::Waiting | Phase::Safe)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Event {
    None = 0,
    PeerHeard = 1,
    Coupled = 2,
    LinkLost = 3,
    LinkBack = 4,
}

/// Most missed samples the estimator is run over (100 ms at 1 kHz).
pub const MAX_CATCH_UP: u64 = 100;

#[derive(Clone, Debug)]
pub struct Params {
    pub role: Role,
    pub kind: Kind,
    pub est: est::Params,
    pub mode: Mode,
    pub coupling: Vec<cp::Gains>, // per joint
    pub history_size: usize,      // matched: the master's own states kept
    pub se: se::Kind,
    pub se_gains: Vec<se::Gains>, // per joint
    pub se_to_law: bool,          // false: the estimate feeds the estimator only
    // study only (`teleop study floor fed`): the state estimate driven by u + u_f/k, u_f the
    // estimator's force value after its last update at the last state
    pub se_force_fed: bool,
    pub u_max: Vec<f64>,
    pub safe_damping: Vec<f64>,   // force per deg/s
    pub hold_stiffness: Vec<f64>, // slave: force per deg toward the held position
    pub dt: f64,
    pub timeout_s: f64,
    pub ramp_s: f64,
    pub n: usize,
    // a coupled arm: the step takes its modelled load (`Load`); `load_interval`: the load holds
    // the arm's dynamics too, and the last step is re-run with that interval's (`Load::redo`)
    pub load: bool,
    pub load_interval: bool,
}

/// A coupled arm's modelled load per joint in force units, computed by the caller (Pinocchio,
/// `common/control/load.py`) before the step: `now` at this sample's (x1, x2) (the state the
/// step lives on, `estimate`), without acceleration; `redo` (`load_interval` only) at the last
/// sample's (x1, x2) with the acceleration over the interval since, for the re-run of the last
/// step. It leaves at the estimator's input (u − load / k), so the force channel is the contact
/// alone, and is fed forward into the command (gravity compensation).
#[derive(Clone, Copy, Debug)]
pub struct Load<'a> {
    pub now: &'a [f64],
    pub redo: Option<&'a [f64]>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Last {
    pub x1: Vec<f64>,
    pub x2: Vec<f64>,
    pub u: Vec<f64>,
    pub load: Vec<f64>, // the modelled load the step used (zeros without one)
}

#[derive(Clone, Debug, PartialEq)]
pub struct State {
    pub est: Vec<StateVec>,
    pub phase: Phase,
    pub gain: f64,
    pub hold_x: Vec<f64>,
    pub last: Option<Last>, // (x1, x2, u) of the previous step, for `catch_up`
    pub est_len: usize,     // values of the estimator's state in each `StateVec`
    pub coupling: Vec<JointState>,
    pub hist: Option<History>,
    pub obs: Vec<se::State>,  // the state estimate's own state, per joint
    // (estimator state, output) each joint's last step started from, for its re-run over its
    // interval (`Params::load_interval`); empty otherwise
    pub prev: Vec<(StateVec, Output)>,
}

/// The delay mode's state at start, or once the other side is a new process.
fn coupling_init(p: &Params) -> (Vec<JointState>, Option<History>) {
    let hist = (p.mode == Mode::Matched).then(|| History::new(p.history_size, p.n));
    (vec![JointState::new(); p.n], hist)
}

/// The packet a side sends for its sample: x1, x2, u_f and the delay mode's three values.
pub const PACKET_LEN: usize = 6;

#[derive(Clone, Debug, PartialEq)]
pub struct Out {
    pub u: Vec<f64>,     // applied (saturated) command
    pub u_raw: Vec<f64>, // before saturation
    pub packet: [Vec<f64>; PACKET_LEN],
    pub est: Vec<Output>,
    pub diag: [Vec<f64>; 3], // the mode's (energy_in, energy_out, dissipated)
    pub event: Event,
}

/// (phase, gain, event) of this tick from the previous phase and whether data is fresh.
pub fn supervise(p: &Params, was: Phase, gain: f64, fresh: bool) -> (Phase, f64, Event) {
    let (phase, mut gain, event) = if was.safe() {
        if !fresh {
            return (was, 0.0, Event::None);
        }
        (Phase::Ramp, 0.0, if was == Phase::Waiting { Event::PeerHeard } else { Event::LinkBack })
    } else if !fresh {
        return (Phase::Safe, 0.0, Event::LinkLost);
    } else {
        (was, gain, Event::None)
    };
    if phase == Phase::Ramp {
        let g = gain + if p.ramp_s > 0.0 { p.dt / p.ramp_s } else { 1.0 };
        gain = if g < 1.0 { g } else { 1.0 };
        if gain >= 1.0 {
            return (Phase::Coupled, 1.0, if event == Event::None { Event::Coupled } else { event });
        }
    }
    (phase, gain, event)
}

/// The role's half of (16), unsaturated (`master::half`, `slave::half`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn half(role: Role, kp: f64, kd: f64, k: f64, x1: f64, x2: f64, x1r: f64, x2r: f64, ufr: f64,
            gain: f64) -> f64 {
    match role {
        Role::Master => master::half(kp, kd, k, x1, x2, x1r, x2r, ufr, gain),
        Role::Slave => slave::half(kp, kd, k, x1, x2, x1r, x2r, ufr, gain),
    }
}

/// The role's safe behaviour (`master::safe`, `slave::safe`): the master damps and leaves the
/// operator's hand free, the slave holds the position it had with damping.
#[inline(always)]
pub fn safe(role: Role, damping: f64, stiffness: f64, x1: f64, x2: f64, hold_x: f64) -> f64 {
    match role {
        Role::Master => master::safe(damping, x2),
        Role::Slave => slave::safe(damping, stiffness, x1, x2, hold_x),
    }
}

/// The command clipped to ±u_max.
pub fn saturate(u: f64, u_max: f64) -> f64 {
    if u < -u_max { -u_max } else if u > u_max { u_max } else { u }
}

pub fn init(p: &Params, x1: &[f64], x2: &[f64], phase: Phase) -> State {
    let est = (0..p.n).map(|i| est::init(p.kind, &p.est.at(i), at(x1, i), at(x2, i))).collect();
    let (coupling, hist) = coupling_init(p);
    State {
        coupling,
        hist,
        obs: (0..p.n).map(|i| se::init(p.se, at(x1, i), at(x2, i))).collect(),
        est,
        phase,
        gain: if phase == Phase::Coupled { 1.0 } else { 0.0 },
        hold_x: (0..p.n).map(|i| at(x1, i)).collect(),
        last: None,
        est_len: p.kind.state_len(),
        prev: Vec::new(),
    }
}

/// The state once the other side is a new process: safe (holding where it is) until its
/// fresh data ramps the coupling in again.
pub fn peer_restarted(p: &Params, s: &State, x1: &[f64]) -> State {
    let mut r = s.clone();
    (r.coupling, r.hist) = coupling_init(p);
    r.gain = 0.0;
    if !s.phase.safe() {
        r.phase = Phase::Safe;
        r.hold_x = (0..s.hold_x.len()).map(|i| at(x1, i)).collect();
    }
    r
}

/// The estimator of joint `i` over `missed` samples the loop skipped since `last`: the plant
/// kept the last command on meanwhile, so it is run with that command and measurements
/// interpolated between the previous ones and these (docs/design.md). With a modelled load,
/// the estimator's input is u − load / k there too, the load interpolated between the previous
/// sample's and this one's: the load is a model of the arm (Pinocchio), which the crate cannot
/// evaluate at the points in between, and calling it up to `MAX_CATCH_UP` times from the tick
/// would make a late tick later still. Gravity is smooth in q, so over a catch-up (the
/// positions interpolated linearly as well) the error is second order in the motion across it.
#[allow(clippy::too_many_arguments)]
fn catch_up(kind: Kind, p: &Params, g: &est::Gains, mut s: StateVec, last: &Last, i: usize, x1: f64, x2: f64,
            load: f64, missed: u64) -> StateVec {
    let (x1p, x2p, u, lp) = (last.x1[i], last.x2[i], last.u[i], last.load[i]);
    let m = missed.min(MAX_CATCH_UP);
    for j in 1..=m {
        let f = j as f64 / (m + 1) as f64;
        let (xi1, xi2) = (x1p + f * (x1 - x1p), x2p + f * (x2 - x2p));
        let ui = if p.load { u - (lp + f * (load - lp)) / g.force_coeff } else { u };
        let o = est::output(kind, g, &s, xi1, xi2);
        s = est::update(kind, g, &s, &o, xi1, xi2, ui, p.dt);
    }
    s
}

/// What stage one knows of one joint at sample n before the remote packet is read.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointOut {
    pub obs: se::State,  // the state estimate's state after this sample
    pub est: StateVec,   // the estimator state the output is taken from (after catch-up)
    pub out: Output,
    pub xe1: f64,        // the (x1, x2) the estimator lives on
    pub xe2: f64,
    pub packet: [f64; PACKET_LEN], // what to send for this sample
    pub load: f64,       // the modelled load at this sample (0 without one)
}

/// What stage two gives of one joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointCmd {
    pub u: f64,     // applied (saturated) command
    pub u_raw: f64, // before saturation
    pub diag: [f64; 3],
}

/// Stage one of joint i: the state the step lives on (the measurement through the state
/// estimate, driven by the command applied over the last period), the estimator output of
/// sample n and the packet to send. Every field of the packet is known before the remote packet
/// is read, so the batch simulator exchanges the packets of one sample between the two stages.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn output_joint(kind: Kind, p: &Params, s: &State, i: usize, x1: &[f64], x2: &[f64], missed: u64,
                load: Option<&Load>) -> JointOut {
    let g = p.est.get(i);
    let (y1, y2) = (at(x1, i), at(x2, i));
    let (obs, xe1, xe2) = estimate_joint(kind, p, s, i, y1, y2);
    // the law and the packet: the estimate, or the measurement (`se_to_law`)
    let (x1i, x2i) = if p.se_to_law { (xe1, xe2) } else { (y1, y2) };
    let mut es = s.est[i];
    let mut li = 0.0;
    if let (true, Some(l)) = (p.load, load) {
        li = at(l.now, i);
        // the arm's dynamics belong to the interval the acceleration was measured over: the
        // last step is re-run, from where it started, with that interval's load
        if let (true, Some(redo), Some(last), Some((e0, o0))) =
            (p.load_interval, l.redo, &s.last, s.prev.get(i)) {
            es = est::update(kind, g, e0, o0, last.x1[i], last.x2[i],
                             last.u[i] - at(redo, i) / g.force_coeff, p.dt);
        }
    }
    if let (Some(l), true) = (&s.last, missed > 0) {
        es = catch_up(kind, p, g, es, l, i, xe1, xe2, li, missed);
    }
    let eo = est::output(kind, g, &es, xe1, xe2);
    let [a0, a1, a2] = cp::aux(p.mode, &s.coupling[i]);
    JointOut { obs, est: es, out: eo, xe1, xe2, packet: [x1i, x2i, eo.u_f, a0, a1, a2], load: li }
}

/// The state estimate of joint i at this sample: (its next state, x1, x2 the step lives on),
/// driven by the command applied over the last period.
#[inline(always)]
fn estimate_joint(kind: Kind, p: &Params, s: &State, i: usize, y1: f64, y2: f64) -> (se::State, f64, f64) {
    let g = p.est.get(i);
    let sg = &p.se_gains[i];
    let u_prev = match &s.last {
        None => 0.0,
        Some(l) if p.se_force_fed => {
            let f = est::output(kind, g, &s.est[i], l.x1[i], l.x2[i]).u_f;
            l.u[i] + f * (sg.a23 / sg.b2)             // a23 / b2 = 1 / k
        }
        Some(l) => l.u[i],
    };
    se::step(p.se, sg, &s.obs[i], y1, y2, u_prev, p.dt)
}

/// The (x1, x2) each joint's step lives on at this sample (the measurement through the state
/// estimate): where a coupled arm's caller evaluates its modelled load (`Load::now`).
pub fn estimate(p: &Params, s: &State, x1: &[f64], x2: &[f64]) -> (Vec<f64>, Vec<f64>) {
    (0..p.n).map(|i| {
        let (_, a, b) = estimate_joint(p.kind, p, s, i, at(x1, i), at(x2, i));
        (a, b)
    }).unzip()
}

/// What the supervisor decided for this tick, for every joint's stage two.
#[derive(Clone, Copy, Debug)]
struct Decision {
    gain: f64,
    keep_hold: bool,
}

/// Stage two of joint i, `held` its held position and `cs` its mode's state (moved on in
/// place): the role's half through the delay mode blended with its safe behaviour, saturation,
/// and the estimator update with the applied command: (the estimator's next state, the held
/// position, the command).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn command_joint(kind: Kind, p: &Params, held: f64, cs: &mut JointState, hist: &mut Option<History>, d: Decision,
                 i: usize, j: &JointOut, remote: Option<Pk>) -> (StateVec, f64, JointCmd) {
    let pk = &j.packet;
    let local = Pk { x1: pk[0], x2: pk[1], u_f: pk[2], a0: pk[3], a1: pk[4], a2: pk[5] };
    let hold_x = if d.keep_hold { held } else { local.x1 };
    // the mode runs on every tick with remote data, so its own state (sample counter and
    // echo, energies, history) stays current in ramp and safe mode too
    let (u_c, diag) = match remote {
        Some(rp) => {
            let (new, u_c, diag) = cp::command(p.mode, p.role, &p.coupling[i], cs, hist, i, &local, &rp, 1.0, p.dt);
            *cs = new;
            (u_c, diag)
        }
        None => (0.0, [0.0; 3]),
    };
    let gain = d.gain;
    let u_raw = if gain >= 1.0 {
        u_c
    } else {
        let sf = safe(p.role, at(&p.safe_damping, i), at(&p.hold_stiffness, i), local.x1, local.x2, hold_x);
        if gain > 0.0 { gain * u_c + (1.0 - gain) * sf } else { sf }
    };
    let g = p.est.get(i);
    // gravity compensation: the modelled load fed forward, so that neither arm sags (only the
    // static part: the dynamics of a measured acceleration fed forward is positive acceleration
    // feedback); the estimator is driven by what is left for the contact
    let fed = if p.load { j.load / g.force_coeff } else { 0.0 };
    let u_raw = u_raw + fed;
    let u = saturate(u_raw, at(&p.u_max, i));
    let e = est::update(kind, g, &j.est, &j.out, j.xe1, j.xe2, u - fed, p.dt);
    (e, hold_x, JointCmd { u, u_raw, diag })
}

/// Joint i's values of the remote packet's columns.
#[inline(always)]
fn remote_at(r: &[Vec<f64>; PACKET_LEN], i: usize) -> Pk {
    Pk { x1: at(&r[0], i), x2: at(&r[1], i), u_f: at(&r[2], i), a0: at(&r[3], i), a1: at(&r[4], i),
         a2: at(&r[5], i) }
}

/// The supervisor's (phase, event) and every joint's `Decision`.
fn decide(p: &Params, s: &State, remote: bool, remote_age_s: Option<f64>) -> (Phase, Event, Decision) {
    let fresh = remote && remote_age_s.is_some_and(|a| a <= p.timeout_s);
    let (phase, gain, event) = supervise(p, s.phase, s.gain, fresh);
    (phase, event, Decision { gain, keep_hold: phase.safe() && s.phase.safe() })
}

/// `$f::<K>($args)` with the estimator kind as the constant `K` (`Kind::ALL[K]`): a joint loop
/// then holds one estimator's equations inlined, with no match per joint.
macro_rules! by_kind {
    ($kind:expr, $f:ident($($a:expr),*)) => {
        match $kind {
            Kind::Dob => $f::<0>($($a),*),
            Kind::Asmo => $f::<1>($($a),*),
            Kind::Smado => $f::<2>($($a),*),
            Kind::Asmado => $f::<3>($($a),*),
        }
    };
}

/// Stage one into `out` (one `JointOut` per joint, `output_joint`).
pub fn output_into(p: &Params, s: &State, x1: &[f64], x2: &[f64], missed: u64, load: Option<&Load>,
                   out: &mut Vec<JointOut>) {
    by_kind!(p.kind, output_into_k(p, s, x1, x2, missed, load, out))
}

#[inline(always)] // into the batch's sample loop, compiled for its CPU (batch.rs)
fn output_into_k<const K: usize>(p: &Params, s: &State, x1: &[f64], x2: &[f64], missed: u64,
                                 load: Option<&Load>, out: &mut Vec<JointOut>) {
    out.clear();
    out.extend((0..p.n).map(|i| output_joint(Kind::ALL[K], p, s, i, x1, x2, missed, load)));
}

/// Stage one as a pure function.
pub fn output(p: &Params, s: &State, x1: &[f64], x2: &[f64], missed: u64, load: Option<&Load>) -> Vec<JointOut> {
    let mut o = Vec::with_capacity(p.n);
    output_into(p, s, x1, x2, missed, load, &mut o);
    o
}

/// Stage two (`command_joint`) with the state advanced in place, as the batch simulator runs it:
/// `sent` stage one's joints, `remote` the newest received packet's columns (None: nothing
/// yet), `remote_age_s` its age; one `JointCmd` per joint into `out`.
pub fn command_into(p: &Params, s: &mut State, sent: &[JointOut], remote: Option<&[Vec<f64>; PACKET_LEN]>,
                    remote_age_s: Option<f64>, out: &mut Vec<JointCmd>) -> Event {
    by_kind!(p.kind, command_into_k(p, s, sent, remote, remote_age_s, out))
}

#[inline(always)]
fn command_into_k<const K: usize>(p: &Params, s: &mut State, sent: &[JointOut],
                                  remote: Option<&[Vec<f64>; PACKET_LEN]>, remote_age_s: Option<f64>,
                                  out: &mut Vec<JointCmd>) -> Event {
    let n = p.n;
    let (phase, event, d) = decide(p, s, remote.is_some(), remote_age_s);
    out.clear();
    let mut hist = s.hist.take();
    let mut last = s.last.take().unwrap_or_else(|| Last { x1: vec![0.0; n], x2: vec![0.0; n], u: vec![0.0; n],
                                                              load: vec![0.0; n] });
    if p.load_interval {
        s.prev.clear();
        s.prev.extend(sent.iter().take(n).map(|j| (j.est, j.out)));
    }
    // every column as a slice of n: the loop carries no bounds checks
    let (est, obs, held, coupling) = (&mut s.est[..n], &mut s.obs[..n], &mut s.hold_x[..n], &mut s.coupling[..n]);
    let (lx1, lx2, lu, lload) = (&mut last.x1[..n], &mut last.x2[..n], &mut last.u[..n], &mut last.load[..n]);
    // a packet of one value per joint (the batch's) as slices of n; else column by column
    let whole = remote.filter(|r| r.iter().all(|c| c.len() == n));
    let rc: [&[f64]; PACKET_LEN] = std::array::from_fn(|k| whole.map_or(&[][..], |r| &r[k][..n]));
    for (i, j) in sent[..n].iter().enumerate() {
        let rp = match (whole, remote) {
            (Some(_), _) => Some(Pk { x1: rc[0][i], x2: rc[1][i], u_f: rc[2][i], a0: rc[3][i], a1: rc[4][i],
                                      a2: rc[5][i] }),
            (None, r) => r.map(|r| remote_at(r, i)),
        };
        let (e, hold_x, cmd) = command_joint(Kind::ALL[K], p, held[i], &mut coupling[i], &mut hist, d, i, j, rp);
        lload[i] = j.load;
        est[i] = e;
        obs[i] = j.obs;
        held[i] = hold_x;
        (lx1[i], lx2[i], lu[i]) = (j.xe1, j.xe2, cmd.u);
        out.push(cmd);
    }
    (s.hist, s.last) = (hist, Some(last));
    (s.phase, s.gain) = (phase, d.gain);
    event
}

/// One tick, the two stages in turn (a process's): `remote` the newest received packet's
/// columns (None: nothing yet), its age; `missed` the deadlines the loop skipped since the
/// last tick.
#[allow(clippy::too_many_arguments)]
pub fn step(p: &Params, s: &State, x1: &[f64], x2: &[f64], remote: Option<&[Vec<f64>; PACKET_LEN]>,
            remote_age_s: Option<f64>, missed: u64, load: Option<&Load>) -> (State, Out) {
    let n = p.n;
    let (phase, event, d) = decide(p, s, remote.is_some(), remote_age_s);
    let mut new = State { est: Vec::with_capacity(n), phase, gain: d.gain, hold_x: Vec::with_capacity(n),
                          last: None, est_len: s.est_len, coupling: Vec::with_capacity(n),
                          hist: s.hist.clone(), obs: Vec::with_capacity(n),
                          prev: Vec::with_capacity(if p.load_interval { n } else { 0 }) };
    let mut last = Last { x1: Vec::with_capacity(n), x2: Vec::with_capacity(n), u: Vec::with_capacity(n),
                          load: Vec::with_capacity(n) };
    let mut out = Out { u: Vec::with_capacity(n), u_raw: Vec::with_capacity(n),
                        packet: std::array::from_fn(|_| Vec::with_capacity(n)), est: Vec::with_capacity(n),
                        diag: std::array::from_fn(|_| Vec::with_capacity(n)), event };
    for i in 0..n {
        let j = output_joint(p.kind, p, s, i, x1, x2, missed, load);
        let mut cs = s.coupling[i];
        let (e, hold_x, cmd) = command_joint(p.kind, p, s.hold_x[i], &mut cs, &mut new.hist, d, i, &j,
                                             remote.map(|r| remote_at(r, i)));
        if p.load_interval {
            new.prev.push((j.est, j.out));
        }
        last.load.push(j.load);
        new.est.push(e);
        new.obs.push(j.obs);
        new.hold_x.push(hold_x);
        new.coupling.push(cs);
        last.x1.push(j.xe1);
        last.x2.push(j.xe2);
        last.u.push(cmd.u);
        out.u.push(cmd.u);
        out.u_raw.push(cmd.u_raw);
        out.est.push(j.out);
        for (c, v) in out.packet.iter_mut().zip(j.packet) {
            c.push(v);
        }
        for (c, v) in out.diag.iter_mut().zip(cmd.diag) {
            c.push(v);
        }
    }
    new.last = Some(last);
    (new, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(role: Role, n: usize) -> Params {
        let g = cp::Gains::from_array(&[2.0, 0.05, 1.0, 0.0, 0.5, 2.0, 0.004, 0.2, 2.0, 2.0, 200.0,
                                        3.0, 0.5]);
        Params {
            role, kind: Kind::Asmado, est: est::Params::uniform(&est::Gains::default(), n),
            mode: Mode::Plain, coupling: vec![g; n], history_size: 2, se: se::Kind::Measured,
            se_gains: vec![se::Gains { a22: 1.0, a23: 0.0, b2: 0.0, l1: 0.0, l2: 0.0, l3: 0.0,
                                       accel_bound: 2000.0 }; n],
            se_to_law: true, se_force_fed: false, u_max: vec![20.0],
            safe_damping: vec![0.1], hold_stiffness: vec![1.0], dt: 0.001, timeout_s: 0.1,
            ramp_s: 0.01, n, load: false, load_interval: false,
        }
    }

    fn remote(x1: f64, x2: f64, uf: f64) -> [Vec<f64>; PACKET_LEN] {
        [vec![x1], vec![x2], vec![uf], vec![0.0], vec![0.0], vec![0.0]]
    }

    #[test]
    fn the_supervisor_ramps_in_couples_and_falls_back_safe() {
        let p = params(Role::Master, 1);
        assert_eq!(supervise(&p, Phase::Waiting, 0.0, false), (Phase::Waiting, 0.0, Event::None));
        let (ph, g, e) = supervise(&p, Phase::Waiting, 0.0, true);
        assert_eq!((ph, e), (Phase::Ramp, Event::PeerHeard));
        assert!((g - 0.1).abs() < 1e-15);                     // dt / ramp_s
        let mut st = (ph, g);
        let mut coupled_at = 0;
        for k in 1..20 {
            let (ph, g, e) = supervise(&p, st.0, st.1, true);
            st = (ph, g);
            if e == Event::Coupled {
                coupled_at = k;
                break;
            }
        }
        assert!((8..=10).contains(&coupled_at), "{coupled_at}");
        assert_eq!(st, (Phase::Coupled, 1.0));
        assert_eq!(supervise(&p, Phase::Coupled, 1.0, false), (Phase::Safe, 0.0, Event::LinkLost));
        assert_eq!(supervise(&p, Phase::Safe, 0.0, true).2, Event::LinkBack);
    }

    #[test]
    fn the_halves_of_16_by_hand() {
        // e_p = 1 − 0.5, ė_p = 0.2 − 0: master (0.3 − 2·0.5 − 0.05·0.2) / 1
        assert!((half(Role::Master, 2.0, 0.05, 1.0, 1.0, 0.2, 0.5, 0.0, 0.3, 1.0) - (0.3 - 1.0 - 0.01)).abs() < 1e-15);
        // the slave pulls toward the master: e = x1(m) − x1(s)
        assert!((half(Role::Slave, 2.0, 0.05, 2.0, 0.5, 0.0, 1.0, 0.2, 0.3, 1.0) - (0.3 + 1.0 + 0.01) / 2.0).abs() < 1e-15);
        assert_eq!(safe(Role::Master, 0.1, 1.0, 5.0, 2.0, 0.0), -0.2);
        assert_eq!(safe(Role::Slave, 0.1, 1.0, 0.5, 0.0, 1.5), 1.0);
        assert_eq!(saturate(30.0, 20.0), 20.0);
        assert_eq!(saturate(-30.0, 20.0), -20.0);
    }

    #[test]
    fn a_coupled_step_applies_the_saturated_law_and_feeds_it_to_the_estimator() {
        let mut p = params(Role::Slave, 1);
        p.u_max = vec![0.5];
        let s = init(&p, &[0.0], &[0.0], Phase::Coupled);
        let (s1, out) = step(&p, &s, &[0.0], &[0.0], Some(&remote(1.0, 0.0, 0.0)), Some(0.0), 0, None);
        assert_eq!(out.u_raw, vec![2.0]);                     // k_p e_p = 2
        assert_eq!(out.u, vec![0.5]);
        assert_eq!(out.event, Event::None);
        let g = p.est.at(0);
        let o = est::output(Kind::Asmado, &g, &s.est[0], 0.0, 0.0);
        assert_eq!(s1.est[0], est::update(Kind::Asmado, &g, &s.est[0], &o, 0.0, 0.0, 0.5, p.dt));
        assert_eq!(out.packet[2], vec![o.u_f]);
        assert_eq!(s1.last.unwrap().u, vec![0.5]);
    }

    #[test]
    fn waiting_the_slave_holds_and_an_old_packet_is_not_fresh() {
        let p = params(Role::Slave, 2);
        let s = init(&p, &[1.0, -1.0], &[0.0], Phase::Waiting);
        let (s1, out) = step(&p, &s, &[0.5, -1.0], &[0.0], Some(&remote(3.0, 0.0, 0.0)), Some(0.5), 0, None);
        assert_eq!(s1.phase, Phase::Waiting);
        assert_eq!(out.u, vec![0.5, 0.0]);                    // k_h (hold − x1)
        assert_eq!(s1.hold_x, vec![1.0, -1.0]);
        let r = peer_restarted(&p, &init(&p, &[0.0], &[0.0], Phase::Coupled), &[0.2, 0.3]);
        assert_eq!((r.phase, r.gain, r.hold_x.clone()), (Phase::Safe, 0.0, vec![0.2, 0.3]));
    }

    #[test]
    fn catch_up_runs_the_estimator_over_the_missed_samples() {
        let p = params(Role::Master, 1);
        let s = init(&p, &[0.0], &[0.0], Phase::Coupled);
        let r = remote(0.0, 0.0, 0.0);
        let (s1, _) = step(&p, &s, &[0.0], &[1.0], Some(&r), Some(0.0), 0, None);
        let (a, _) = step(&p, &s1, &[0.003], &[1.0], Some(&r), Some(0.0), 2, None);
        // by hand: two interpolated samples with the last command, then this one
        let g = p.est.at(0);
        let last = s1.last.clone().unwrap();
        let mut e = s1.est[0];
        for f in [1.0 / 3.0, 2.0 / 3.0] {
            let (y1, y2) = (f * 0.003, 1.0);
            let o = est::output(Kind::Asmado, &g, &e, y1, y2);
            e = est::update(Kind::Asmado, &g, &e, &o, y1, y2, last.u[0], p.dt);
        }
        let (b, _) = step(&p, &State { est: vec![e], ..s1.clone() }, &[0.003], &[1.0], Some(&r), Some(0.0), 0, None);
        assert_eq!(a.est, b.est);
    }

    #[test]
    fn a_modelled_load_is_fed_forward_and_leaves_at_the_estimators_input() {
        let mut p = params(Role::Slave, 2);
        p.load = true;
        p.est = est::Params::uniform(&est::Gains { force_coeff: 2.0, ..est::Gains::default() }, 2);
        let s = init(&p, &[0.0], &[0.0], Phase::Coupled);
        let load = [0.4, -1.0];
        let l = Load { now: &load, redo: None };
        let r = remote(1.0, 0.0, 0.0);
        let (s1, out) = step(&p, &s, &[0.0], &[0.0], Some(&r), Some(0.0), 0, Some(&l));
        let (s0, out0) = step(&Params { load: false, ..p.clone() }, &s, &[0.0], &[0.0], Some(&r), Some(0.0), 0, None);
        let g = p.est.at(0);
        for (i, l) in load.iter().enumerate() {
            assert_eq!(out.u_raw[i], out0.u_raw[i] + l / 2.0);            // load / k fed forward
            let o = est::output(Kind::Asmado, &g, &s.est[i], 0.0, 0.0);
            assert_eq!(s1.est[i], est::update(Kind::Asmado, &g, &s.est[i], &o, 0.0, 0.0,
                                              out.u[i] - l / 2.0, p.dt));
        }
        // unsaturated, the estimator sees what it would without the load: the contact's command
        for (x, y) in s1.est.iter().flatten().zip(s0.est.iter().flatten()) {
            assert!((x - y).abs() <= 1e-12, "{:?} {:?}", s1.est, s0.est);   // (u + l/k) − l/k rounds
        }
        assert_eq!(s1.last.as_ref().unwrap().load, load.to_vec());
        // a side with a load and none given: as without one (the binding refuses that)
        let (_, none) = step(&p, &s, &[0.0], &[0.0], Some(&r), Some(0.0), 0, None);
        assert_eq!(none.u_raw, out0.u_raw);
    }

    #[test]
    fn catch_up_interpolates_the_load_and_the_interval_re_runs_the_last_step() {
        let mut p = params(Role::Master, 1);
        p.load = true;
        let s = init(&p, &[0.0], &[0.0], Phase::Coupled);
        let r = remote(0.0, 0.0, 0.0);
        let (s1, _) = step(&p, &s, &[0.0], &[1.0], Some(&r), Some(0.0), 0, Some(&Load { now: &[0.3], redo: None }));
        let (a, _) = step(&p, &s1, &[0.003], &[1.0], Some(&r), Some(0.0), 2, Some(&Load { now: &[0.6], redo: None }));
        let g = p.est.at(0);
        let last = s1.last.clone().unwrap();
        let mut e = s1.est[0];
        for (f, l) in [(1.0 / 3.0, 0.4), (2.0 / 3.0, 0.5)] {
            let (y1, y2) = (f * 0.003, 1.0);
            let o = est::output(Kind::Asmado, &g, &e, y1, y2);
            e = est::update(Kind::Asmado, &g, &e, &o, y1, y2, last.u[0] - l, p.dt);
        }
        let (b, _) = step(&p, &State { est: vec![e], ..s1.clone() }, &[0.003], &[1.0], Some(&r), Some(0.0), 0,
                          Some(&Load { now: &[0.6], redo: None }));
        for (x, y) in a.est[0].iter().zip(b.est[0]) {
            assert!((x - y).abs() <= 1e-12 * (1.0 + y.abs()), "{:?} {:?}", a.est, b.est);  // 0.3 + f·0.3 rounds
        }
        // interval: the last step again from where it started, with the redo's load
        let q = Params { load_interval: true, ..p.clone() };
        let (t1, _) = step(&q, &s, &[0.0], &[1.0], Some(&r), Some(0.0), 0, Some(&Load { now: &[0.3], redo: None }));
        assert_eq!(t1.prev.len(), 1);
        let (t2, _) = step(&q, &t1, &[0.001], &[1.0], Some(&r), Some(0.0), 0, Some(&Load { now: &[0.3], redo: Some(&[0.9]) }));
        let (e0, o0) = t1.prev[0];
        let redone = est::update(Kind::Asmado, &g, &e0, &o0, 0.0, 1.0, t1.last.as_ref().unwrap().u[0] - 0.9, p.dt);
        let (t3, _) = step(&p, &State { est: vec![redone], ..t1.clone() }, &[0.001], &[1.0], Some(&r), Some(0.0), 0,
                           Some(&Load { now: &[0.3], redo: None }));
        assert_eq!(t2.est, t3.est);
        assert_ne!(t2.est, step(&q, &t1, &[0.001], &[1.0], Some(&r), Some(0.0), 0,
                                Some(&Load { now: &[0.3], redo: Some(&[0.3]) })).0.est);
    }

    #[test]
    fn a_force_fed_observer_predicts_the_motion_the_estimated_force_drives() {
        // a DOB left estimating a force, no command: the plain observer predicts no motion,
        // the fed one dt·F/M in the force's direction
        let mut p = params(Role::Slave, 1);
        p.kind = Kind::Dob;
        p.se = se::Kind::Luenberger;
        p.se_gains = vec![se::Gains { a22: 1.0 - 0.001 * 0.04 / 0.0025, a23: 0.001 / 0.0025,
                                      b2: 0.001 / 0.0025, l1: 0.5, l2: 10.0, l3: 2.0,
                                      accel_bound: 2000.0 }];
        for force in [0.5, -0.5] {
            let mut s = init(&p, &[0.0], &[0.0], Phase::Coupled);
            s.est[0][0] = force;                         // ζ
            s.last = Some(Last { x1: vec![0.0], x2: vec![0.0], u: vec![0.0], load: vec![0.0] });
            let plain = output(&p, &s, &[0.0], &[0.0], 0, None);
            let fed = output(&Params { se_force_fed: true, ..p.clone() }, &s, &[0.0], &[0.0], 0, None);
            assert_eq!(plain[0].obs[1], 0.0);
            assert!(fed[0].obs[1] != 0.0 && fed[0].obs[1].signum() == force.signum(), "{:?}", fed[0].obs);
        }
    }
}
