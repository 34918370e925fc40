//! The simulated plants of the paper's experiment (Table I): the joint (1) with its friction and
//! cogging, the operator model (43) pushing the master, the unilateral Kelvin-Voigt wall the
//! slave meets, and the sensor between the true state and the side (quantisation, the velocity
//! filter, the MIT reply's fields, a delay of whole samples). All in the paper's units: degrees,
//! deg/s, force units.
//!
//! A `Plant` is a set of lanes, each one joint with its own parameters and environment (an
//! operator or a wall); `step` integrates every lane over one control period with the command
//! held (ZOH), by RK4 or semi-implicit Euler over sub-steps. The configuration keys that make
//! these parameters are read in Python (`sim/batch/models.py`).

use std::f64::consts::PI;

use crate::estimators::sign;

/// The operator's desired-position profile (config `operator.kind`).
#[derive(Clone, Debug, PartialEq)]
pub enum Profile {
    Table1,                                  // x_h(t) of Table I, for 4 < t ≤ 14
    Constant,                                // target_deg over (start_s, stop_s]
    Script { t: Vec<f64>, x: Vec<f64> },     // piecewise linear over (t[0], t[last]]
    None,
}

/// One lane's operator: a spring-damper toward its profile while it acts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Operator {
    pub stiffness: f64,
    pub damping: f64,
    pub target_deg: f64,
    pub start_s: f64,
    pub stop_s: f64,
    pub scale: f64,   // x_h is the profile's times this
    pub phase_s: f64, // the profile runs this much later
}

/// One lane's wall: −(K_e (x − x_e) + D_e ẋ) while penetrated, and it only pushes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wall {
    pub position: f64,
    pub stiffness: f64,
    pub damping: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Env {
    Operator(Operator),
    Wall(Wall),
}

/// One lane's true joint (1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Joint {
    pub mass: f64,
    pub damping: f64,     // all viscous friction of the true joint
    pub force_coeff: f64, // the true k, torque-constant error included
    pub coulomb: f64,
    pub cogging: f64,     // ripple amplitude
    pub cogging_period_deg: f64,
    pub load: f64,        // constant load (gravity-like)
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    Rk4,
    Euler, // semi-implicit
}

/// Table I's x_h(t) (deg), for 4 < t ≤ 14.
pub fn table1_target(t: f64) -> f64 {
    if 8.0 < t && t <= 10.0 {
        return (PI * (t - 8.0)).sin() + 5.76;
    }
    -0.24 * (t - 9.0) * (t - 9.0) + 6.0
}

/// numpy's `interp` for increasing `xp`, inside [xp[0], xp[last]].
fn interp(x: f64, xp: &[f64], fp: &[f64]) -> f64 {
    let last = xp.len() - 1;
    if x >= xp[last] {
        return fp[last];
    }
    if x <= xp[0] {
        return fp[0];
    }
    let j = xp.partition_point(|&v| v <= x) - 1;
    let slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]);
    let y = slope * (x - xp[j]) + fp[j];
    if y.is_nan() {
        let y2 = slope * (x - xp[j + 1]) + fp[j + 1];
        if y2.is_nan() && fp[j] == fp[j + 1] { fp[j] } else { y2 }
    } else {
        y
    }
}

/// (acts, x_h) at time t: whether the operator acts and where it wants to be.
pub fn operator_target(profile: &Profile, o: &Operator, t: f64) -> (bool, f64) {
    let t = t - o.phase_s;
    let (active, x) = match profile {
        Profile::Table1 => {
            let a = 4.0 < t && t <= 14.0;
            (a, if a { table1_target(t) } else { 0.0 })
        }
        // the constant target is where the operator wants to be even while it does not act
        Profile::Constant => (t > o.start_s && t <= o.stop_s, o.target_deg),
        Profile::Script { t: st, x: sx } => {
            let a = st[0] < t && t <= st[st.len() - 1];
            (a, if a { interp(t, st, sx) } else { 0.0 })
        }
        Profile::None => (false, 0.0),
    };
    (active, if o.scale != 1.0 { x * o.scale } else { x })
}

/// The external force on a lane: the operator's K_h (x_h − x) − D_h ẋ while it acts (T_f(m) of
/// (43)), or the wall's; `target` the operator's (acts, x_h) at this time.
#[inline]
pub fn env_force(env: &Env, target: (bool, f64), x: f64, v: f64) -> f64 {
    match env {
        Env::Operator(o) => {
            if target.0 { (target.1 - x) * o.stiffness - o.damping * v } else { 0.0 }
        }
        Env::Wall(w) => {
            let f = (w.position - x) * w.stiffness - w.damping * v;
            if x - w.position > 0.0 { if f < 0.0 { f } else { 0.0 } } else { 0.0 }
        }
    }
}

/// ẍ of (1): (k u + T_f − B ẋ + load − F_c sign(ẋ) + cogging(x)) / M, with k u given.
#[inline]
pub fn accel(j: &Joint, inv_m: f64, x: f64, v: f64, ku: f64, f_ext: f64) -> f64 {
    let mut f = f_ext + ku - j.damping * v + j.load;
    if j.coulomb != 0.0 {
        f -= j.coulomb * sign(v);
    }
    if j.cogging != 0.0 {
        f += -j.cogging * ((2.0 * PI) * x / j.cogging_period_deg).sin();
    }
    f * inv_m
}

/// Lanes of true joints with their environments.
///
/// `step` runs lane by lane inside each stage of the integrator (structure of arrays), so the
/// compiler can vectorise it; the arithmetic of each lane is `accel`'s and `env_force`'s, in
/// their order, so a lane gives the bits it gives alone.
#[derive(Clone, Debug)]
pub struct Plant {
    pub joints: Vec<Joint>,
    pub env: Vec<Env>,
    pub profile: Profile,
    pub method: Method,
    pub substeps: usize,
    inv_m: Vec<f64>,
    // the lanes' columns for the stage loops
    ke: Vec<f64>,     // the environment's spring: operator K_h or wall K_e
    de: Vec<f64>,     // its damper
    wall: Vec<f64>,   // 1 on a wall's lane (a mask the stage loop selects by)
    b: Vec<f64>,
    k: Vec<f64>,
    load: Vec<f64>,
    rough: bool,      // some lane has Coulomb friction or cogging
    phase: Option<f64>, // the operators' common phase, if they share one
    ops: Vec<usize>,    // the operators' lanes
    op_scale: Vec<f64>, // each operator's scale, in the order of `ops`
    ops_first: bool,    // the operators are lanes 0..ops.len() (a batch's masters)
    unit_scale: bool,   // every operator's scale is 1
}

/// `Plant::step_with`'s work space: 14 columns of the lanes.
#[derive(Clone, Debug)]
pub struct Scratch {
    v: Vec<Vec<f64>>,
}

const X_START: usize = 9;
const X_MID: usize = 10;
const X_END: usize = 11;
const ON_START: usize = 12;
const ON_MID: usize = 13; // the end's flags share the middle's column (set after its last use)

impl Plant {
    pub fn new(joints: Vec<Joint>, env: Vec<Env>, profile: Profile, method: Method, substeps: usize)
               -> Plant {
        let inv_m = joints.iter().map(|j| 1.0 / j.mass).collect();
        let (mut ke, mut de, mut wall) = (vec![], vec![], vec![]);
        let mut phases = vec![];
        for e in &env {
            match e {
                Env::Operator(o) => {
                    ke.push(o.stiffness);
                    de.push(o.damping);
                    wall.push(0.0);
                    phases.push(o.phase_s);
                }
                Env::Wall(w) => {
                    ke.push(w.stiffness);
                    de.push(w.damping);
                    wall.push(1.0);
                }
            }
        }
        let phase = match phases.first() {
            Some(&p) if phases.iter().all(|&q| q == p) => Some(p),
            None => Some(0.0),
            _ => None,
        };
        let ops: Vec<usize> = (0..env.len()).filter(|&i| matches!(env[i], Env::Operator(_))).collect();
        Plant {
            b: joints.iter().map(|j| j.damping).collect(),
            k: joints.iter().map(|j| j.force_coeff).collect(),
            load: joints.iter().map(|j| j.load).collect(),
            rough: joints.iter().any(|j| j.coulomb != 0.0 || j.cogging != 0.0),
            ops: ops.clone(),
            op_scale: ops.iter().map(|&i| match &env[i] { Env::Operator(o) => o.scale, Env::Wall(_) => 1.0 })
                .collect(),
            ops_first: ops.iter().enumerate().all(|(k, &i)| k == i),
            unit_scale: env.iter().all(|e| !matches!(e, Env::Operator(o) if o.scale != 1.0)),
            joints, env, profile, method, substeps: substeps.max(1), inv_m, ke, de, wall, phase,
        }
    }

    pub fn lanes(&self) -> usize {
        self.joints.len()
    }

    /// The operator's (acts, x_h) on lane `i` at time t ((false, 0) on a wall's lane).
    #[inline]
    pub fn target(&self, i: usize, t: f64) -> (bool, f64) {
        match &self.env[i] {
            Env::Operator(o) => operator_target(&self.profile, o, t),
            Env::Wall(_) => (false, 0.0),
        }
    }

    /// The true external force on lane `i` at (x, v, t).
    #[inline]
    pub fn force(&self, i: usize, x: f64, v: f64, t: f64) -> f64 {
        env_force(&self.env[i], self.target(i, t), x, v)
    }

    /// Each operator lane's spring anchor at time t (its x_h) and whether it acts, into
    /// `x0`, `on`; a wall's lane keeps what `Scratch::new` put there (its position, acting).
    fn anchors(&self, t: f64, x0: &mut [f64], on: &mut [f64]) {
        // one profile value for all operators that share a phase (a scale is theirs alone; the
        // constant profile's target and window are each operator's own)
        let shared = match (self.phase, &self.profile) {
            (Some(ph), Profile::Table1 | Profile::Script { .. } | Profile::None) => {
                let o = Operator { stiffness: 0.0, damping: 0.0, target_deg: 0.0, start_s: 0.0,
                                   stop_s: 0.0, scale: 1.0, phase_s: ph };
                Some(operator_target(&self.profile, &o, t))
            }
            _ => None,
        };
        match shared {
            // the operators' scales as a column: `operator_target`'s last step, lane by lane
            Some((a, x)) if self.ops_first => {
                let m = self.ops.len();
                if self.unit_scale {
                    x0[..m].fill(x);
                } else {
                    for (x0, &c) in x0[..m].iter_mut().zip(&self.op_scale) {
                        *x0 = if c != 1.0 { x * c } else { x };
                    }
                }
                on[..m].fill(if a { 1.0 } else { 0.0 });
            }
            Some((a, x)) => {
                for (&i, &c) in self.ops.iter().zip(&self.op_scale) {
                    x0[i] = if c != 1.0 { x * c } else { x };
                    on[i] = if a { 1.0 } else { 0.0 };
                }
            }
            None => {
                for &i in &self.ops {
                    if let Env::Operator(o) = &self.env[i] {
                        let (a, x) = operator_target(&self.profile, o, t);
                        x0[i] = x;
                        on[i] = if a { 1.0 } else { 0.0 };
                    }
                }
            }
        }
    }

    /// The true external force on every lane at (x, v, t) into `f` (`force` lane by lane, the
    /// operators' targets found once): `sc` a work space from `scratch`.
    pub fn forces(&self, sc: &mut Scratch, x: &[f64], v: &[f64], t: f64, f: &mut [f64]) {
        let n = self.lanes();
        let [.., x0, _, _, on, _] = &mut sc.v[..] else { unreachable!("the scratch holds 14 columns") };
        self.anchors(t, x0, on);
        let (x0, on, x, v, f) = (&x0[..n], &on[..n], &x[..n], &v[..n], &mut f[..n]);
        for i in 0..n {
            f[i] = env_force(&self.env[i], (on[i] != 0.0, x0[i]), x[i], v[i]);
        }
    }

    /// Work space for `step_with`, once per plant.
    pub fn scratch(&self) -> Scratch {
        let n = self.lanes();
        let mut s = Scratch { v: vec![vec![0.0; n]; 14] };
        for i in 0..n {
            if let Env::Wall(w) = &self.env[i] {
                for k in [X_START, X_MID, X_END] {
                    s.v[k][i] = w.position;
                }
                for k in [ON_START, ON_MID] {
                    s.v[k][i] = 1.0;
                }
            }
        }
        s
    }

    /// ẍ of every lane at (x, v) with its anchors: `env_force` and `accel` lane by lane.
    #[inline(always)]
    fn accel_all(&self, x: &[f64], v: &[f64], ku: &[f64], x0: &[f64], on: &[f64], out: &mut [f64]) {
        let n = self.lanes();
        let (x, v, ku, x0, on, out) = (&x[..n], &v[..n], &ku[..n], &x0[..n], &on[..n], &mut out[..n]);
        let (ke, de, wall, b, load, inv_m) = (&self.ke[..n], &self.de[..n], &self.wall[..n], &self.b[..n],
                                              &self.load[..n], &self.inv_m[..n]);
        if self.rough {
            for i in 0..n {
                let f_ext = env_force(&self.env[i], (on[i] != 0.0, x0[i]), x[i], v[i]);
                out[i] = accel(&self.joints[i], inv_m[i], x[i], v[i], ku[i], f_ext);
            }
            return;
        }
        for i in 0..n {
            // (x0 − x) K − D ẋ: the operator's spring toward x_h, or the wall's (x0 its position)
            let f = (x0[i] - x[i]) * ke[i] - de[i] * v[i];
            let pushes = x[i] - x0[i] > 0.0 && f < 0.0;
            let acts = if wall[i] != 0.0 { pushes } else { on[i] != 0.0 };
            let f_ext = if acts { f } else { 0.0 };
            out[i] = (f_ext + ku[i] - b[i] * v[i] + load[i]) * inv_m[i];
        }
    }

    #[inline(always)]
    fn step_lanes(&self, sc: &mut Scratch, x: &mut [f64], v: &mut [f64], u: &[f64], t0: f64, dt: f64,
                  held: bool) {
        let n = self.lanes();
        let [ku, a1, a2, a3, a4, xs, vb, vc, vd, x_start, x_mid, x_end, on_start, on_mid] = &mut sc.v[..] else {
            unreachable!("the scratch holds 14 columns")
        };
        // every column as a slice of n: the loops below then carry no bounds checks
        let (x, v, u) = (&mut x[..n], &mut v[..n], &u[..n]);
        let [ku, a1, a2, a3, a4, xs, vb, vc, vd] = [ku, a1, a2, a3, a4, xs, vb, vc, vd].map(|c| &mut c[..n]);
        let [mut x_start, x_mid, mut x_end, mut on_start, mut on_mid] =
            [x_start, x_mid, x_end, on_start, on_mid].map(|c| &mut c[..n]);
        for i in 0..n {
            ku[i] = self.k[i] * u[i];
        }
        let h = dt / self.substeps as f64;
        let (hh, h6) = (0.5 * h, h / 6.0);
        // `held`: the operator's profile stays at t0 over the period (before the experiment)
        let (ht, hth) = if held { (0.0, 0.0) } else { (h, 0.5 * h) };
        let mut t = t0;
        self.anchors(t, x_start, on_start);
        for _ in 0..self.substeps {
            match self.method {
                Method::Rk4 => {
                    self.anchors(t + hth, x_mid, on_mid);
                    self.accel_all(x, v, ku, x_start, on_start, a1);
                    for i in 0..n {
                        vb[i] = v[i] + hh * a1[i];
                        xs[i] = x[i] + hh * v[i];
                    }
                    self.accel_all(xs, vb, ku, x_mid, on_mid, a2);
                    for i in 0..n {
                        vc[i] = v[i] + hh * a2[i];
                        xs[i] = x[i] + hh * vb[i];
                    }
                    self.accel_all(xs, vc, ku, x_mid, on_mid, a3);
                    for i in 0..n {
                        vd[i] = v[i] + h * a3[i];
                        xs[i] = x[i] + h * vc[i];
                    }
                    // the end of one sub-step is the start of the next (the same sum, the same
                    // time): its anchors go where the next sub-step's start is read
                    self.anchors(t + ht, x_end, on_mid);
                    self.accel_all(xs, vd, ku, x_end, on_mid, a4);
                    for i in 0..n {
                        x[i] += h6 * (v[i] + 2.0 * (vb[i] + vc[i]) + vd[i]);
                        v[i] += h6 * (a1[i] + 2.0 * (a2[i] + a3[i]) + a4[i]);
                    }
                    t += ht;
                    std::mem::swap(&mut x_start, &mut x_end);
                    std::mem::swap(&mut on_start, &mut on_mid);
                }
                Method::Euler => {
                    self.accel_all(x, v, ku, x_start, on_start, a1);
                    for i in 0..n {
                        v[i] += h * a1[i];
                        x[i] += h * v[i];
                    }
                    t += ht;
                    self.anchors(t, x_start, on_start);
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn step_avx512(&self, sc: &mut Scratch, x: &mut [f64], v: &mut [f64], u: &[f64], t0: f64, dt: f64,
                          held: bool) {
        self.step_lanes(sc, x, v, u, t0, dt, held)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn step_avx2(&self, sc: &mut Scratch, x: &mut [f64], v: &mut [f64], u: &[f64], t0: f64, dt: f64,
                        held: bool) {
        self.step_lanes(sc, x, v, u, t0, dt, held)
    }

    /// Every lane over [t0, t0 + dt) under its command held, in place, in `sc` (from
    /// `scratch`). AVX-512 or AVX2 where the CPU has it: wider registers, the same IEEE
    /// operations (no fused multiply-add), the same bits.
    /// `held`: the operator's profile held at t0 over the period (a process's plant before its
    /// experiment starts moves, its operator's profile does not).
    pub fn step_with(&self, sc: &mut Scratch, x: &mut [f64], v: &mut [f64], u: &[f64], t0: f64, dt: f64,
                     held: bool) {
        let n = self.lanes();
        assert!(x.len() == n && v.len() == n && u.len() == n && sc.v.iter().all(|c| c.len() == n));
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked just above)
            return unsafe { self.step_avx512(sc, x, v, u, t0, dt, held) };
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above)
            return unsafe { self.step_avx2(sc, x, v, u, t0, dt, held) };
        }
        self.step_lanes(sc, x, v, u, t0, dt, held)
    }

    /// `step_with` in a work space of its own.
    pub fn step(&self, x: &mut [f64], v: &mut [f64], u: &[f64], t0: f64, dt: f64) {
        self.step_with(&mut self.scratch(), x, v, u, t0, dt, false)
    }

    /// Lane `i` alone over one period: the new (x, v).
    pub fn step_lane(&self, i: usize, x: f64, v: f64, u: f64, t0: f64, dt: f64) -> (f64, f64) {
        let one = Plant::new(vec![self.joints[i]], vec![self.env[i]], self.profile.clone(), self.method,
                             self.substeps);
        let (mut xx, mut vv) = ([x], [v]);
        one.step(&mut xx, &mut vv, &[u], t0, dt);
        (xx[0], vv[0])
    }
}

// -- the sensor ------------------------------------------------------------------------------

/// The MIT reply's field widths (common/motors/protocols/mit/codec.py).
pub const P_FIELD_BITS: u32 = 16;
pub const V_FIELD_BITS: u32 = 12;

/// The sensor of a set of lanes (config `measurement`): the structural switches, one for all,
/// and each lane's coefficients.
#[derive(Clone, Debug, PartialEq)]
pub struct Sensor {
    pub quantized: bool,
    pub fields: bool,         // through the MIT reply's 16/12-bit fields
    pub delay_samples: usize,
    pub resolution_deg: Vec<f64>, // one encoder count at the joint, per lane
    pub alpha: Vec<f64>,          // the velocity low-pass coefficient per sample
    pub p_max_deg: Vec<f64>,
    pub v_max_dps: Vec<f64>,
}

/// One lane's sensor state.
#[derive(Clone, Debug, PartialEq)]
pub struct SensorState {
    pub q_prev: f64,   // previous quantised position
    pub v_filt: f64,   // filtered velocity
    pub queue: std::collections::VecDeque<(f64, f64)>, // the last `delay_samples` readings, oldest first
}

/// x rounded to the encoder's counts (half to even, as numpy's `round`).
#[inline]
pub fn quantize(x: f64, res: f64) -> f64 {
    (x / res).round_ties_even() * res
}

/// x through an MIT field over ±span: clamped, truncated to `bits` (`mit.f2u`), decoded.
#[inline]
pub fn mit_field(x: f64, span: f64, bits: u32) -> f64 {
    let steps = ((1u64 << bits) - 1) as f64;
    let lsb = 2.0 * span / steps;
    let c = if x > -span { x } else { -span };
    let c = if c < span { c } else { span };
    ((c + span) / lsb).floor() * lsb - span
}

impl Sensor {
    #[inline]
    fn col(c: &[f64], i: usize) -> f64 {
        crate::estimators::at(c, i)
    }

    pub fn init(&self, i: usize, x: f64, v: f64) -> SensorState {
        let q = if self.quantized { quantize(x, Self::col(&self.resolution_deg, i)) } else { x };
        let z = v * 0.0;
        SensorState { q_prev: q, v_filt: z, queue: std::iter::repeat((q, z)).take(self.delay_samples).collect() }
    }

    /// The reading is the true state itself (no quantisation, fields or delay).
    pub fn exact(&self) -> bool {
        !self.quantized && !self.fields && self.delay_samples == 0
    }

    /// (measured position, measured velocity) from the true state; the state moves on.
    pub fn measure(&self, i: usize, s: &mut SensorState, x: f64, v: f64, dt: f64) -> (f64, f64) {
        if self.exact() {
            return (x, v);
        }
        let (q, v_f) = if self.quantized {
            let q = quantize(x, Self::col(&self.resolution_deg, i));
            let v_raw = (q - s.q_prev) / dt;
            (q, s.v_filt + Self::col(&self.alpha, i) * (v_raw - s.v_filt))
        } else {
            (x, v)
        };
        let (mut y1, mut y2) = (q, v_f);
        if self.fields {
            y1 = mit_field(y1, Self::col(&self.p_max_deg, i), P_FIELD_BITS);
            y2 = mit_field(y2, Self::col(&self.v_max_dps, i), V_FIELD_BITS);
        }
        s.q_prev = q;
        s.v_filt = v_f;
        if self.delay_samples > 0 {
            s.queue.push_back((y1, y2));
            return s.queue.pop_front().expect("the queue holds delay_samples readings");
        }
        (y1, y2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joint() -> Joint {
        Joint { mass: 0.0025, damping: 0.04, force_coeff: 1.0, coulomb: 0.0, cogging: 0.0,
                cogging_period_deg: 4.0, load: 0.0 }
    }

    fn op() -> Operator {
        Operator { stiffness: 0.1, damping: 0.001, target_deg: 3.0, start_s: 1.0, stop_s: 2.0,
                   scale: 1.0, phase_s: 0.0 }
    }

    #[test]
    fn table1_profile_by_hand() {
        assert_eq!(operator_target(&Profile::Table1, &op(), 4.0), (false, 0.0));
        assert_eq!(operator_target(&Profile::Table1, &op(), 9.0).1, (PI).sin() + 5.76);
        assert!((operator_target(&Profile::Table1, &op(), 5.0).1 - (6.0 - 0.24 * 16.0)).abs() < 1e-15);
        let late = Operator { phase_s: 1.0, scale: 2.0, ..op() };
        assert!((operator_target(&Profile::Table1, &late, 6.0).1 - 2.0 * (6.0 - 0.24 * 16.0)).abs() < 1e-14);
        assert_eq!(operator_target(&Profile::Constant, &op(), 0.5), (false, 3.0));
        assert_eq!(operator_target(&Profile::Constant, &op(), 1.5), (true, 3.0));
        let s = Profile::Script { t: vec![0.0, 1.0, 3.0], x: vec![0.0, 2.0, 0.0] };
        assert_eq!(operator_target(&s, &op(), 0.5), (true, 1.0));
        assert_eq!(operator_target(&s, &op(), 2.0), (true, 1.0));
        assert_eq!(operator_target(&s, &op(), 3.5), (false, 0.0));
    }

    #[test]
    fn the_wall_only_pushes_while_penetrated() {
        let w = Env::Wall(Wall { position: 1.0, stiffness: 10.0, damping: 0.5 });
        assert_eq!(env_force(&w, (false, 0.0), 0.5, 1.0), 0.0);
        assert!((env_force(&w, (false, 0.0), 1.1, 0.0) + 1.0).abs() < 1e-12);
        // moving out fast enough the damper would pull: it does not
        assert_eq!(env_force(&w, (false, 0.0), 1.1, -10.0), 0.0);
    }

    #[test]
    fn rk4_integrates_a_free_damped_joint_exactly_enough() {
        // M ẍ = k u − B ẋ from rest: ẋ(t) = (k u / B)(1 − e^{−B t / M})
        let j = joint();
        let p = Plant::new(vec![j], vec![Env::Wall(Wall { position: 1e9, stiffness: 0.0, damping: 0.0 })],
                           Profile::None, Method::Rk4, 2);
        let (mut x, mut v) = (0.0, 0.0);
        for n in 0..100 {
            (x, v) = p.step_lane(0, x, v, 0.01, n as f64 * 1e-3, 1e-3);
        }
        let tau = j.mass / j.damping;
        let v_exact = 0.01 / j.damping * (1.0 - (-0.1 / tau).exp());
        let x_exact = 0.01 / j.damping * (0.1 - tau * (1.0 - (-0.1 / tau).exp()));
        assert!((v - v_exact).abs() < 1e-9 * v_exact, "{v} {v_exact}");
        assert!((x - x_exact).abs() < 1e-9 * x_exact, "{x} {x_exact}");
        // semi-implicit Euler is first order: close, not exact
        let e = Plant { method: Method::Euler, ..p.clone() };
        let (mut xe, mut ve) = (0.0, 0.0);
        for n in 0..100 {
            (xe, ve) = e.step_lane(0, xe, ve, 0.01, n as f64 * 1e-3, 1e-3);
        }
        assert!((ve - v_exact).abs() < 1e-2 * v_exact && (ve - v_exact).abs() > 1e-9 * v_exact);
        assert!(xe > 0.0);
    }

    #[test]
    fn each_lane_of_a_plant_moves_as_it_would_alone() {
        // lanes of different joints and environments, operators with their own scale and
        // phase: the stage loops give each lane the bits it gets alone
        let ops = [Operator { scale: 0.8, phase_s: 0.3, ..op() }, Operator { scale: 1.0, phase_s: 0.0, ..op() }];
        let env = vec![Env::Operator(ops[0]), Env::Operator(ops[1]),
                       Env::Wall(Wall { position: 1.0, stiffness: 20.0, damping: 0.01 }),
                       Env::Wall(Wall { position: 0.2, stiffness: 200.0, damping: 0.1 })];
        let joints = vec![joint(), Joint { mass: 0.004, ..joint() }, Joint { damping: 0.1, ..joint() }, joint()];
        for method in [Method::Rk4, Method::Euler] {
            let p = Plant::new(joints.clone(), env.clone(), Profile::Table1, method, 3);
            let (mut x, mut v) = (vec![4.0, 5.5, 1.05, 0.3], vec![1.0, -2.0, 30.0, -4.0]);
            let u = [0.3, -0.1, 0.5, 0.0];
            let alone: Vec<(f64, f64)> = (0..4).map(|i| {
                let (mut xi, mut vi) = (x[i], v[i]);
                for n in 0..50 {
                    (xi, vi) = p.step_lane(i, xi, vi, u[i], 7.5 + n as f64 * 1e-3, 1e-3);
                }
                (xi, vi)
            }).collect();
            let mut sc = p.scratch();
            for n in 0..50 {
                p.step_with(&mut sc, &mut x, &mut v, &u, 7.5 + n as f64 * 1e-3, 1e-3, false);
            }
            for i in 0..4 {
                assert_eq!((x[i], v[i]), alone[i], "{method:?} lane {i}");
            }
        }
    }

    #[test]
    fn the_forces_of_all_lanes_are_each_lanes_force() {
        // operators sharing a phase (scaled or not, first or not among the lanes), operators of
        // their own phases, walls: `forces` finds the targets once and gives `force`'s bits
        let o = op();
        let wall = Env::Wall(Wall { position: 1.0, stiffness: 20.0, damping: 0.01 });
        let lanes = [
            vec![Env::Operator(o), Env::Operator(o), wall],
            vec![Env::Operator(Operator { scale: 0.8, ..o }), Env::Operator(o), wall],
            vec![wall, Env::Operator(Operator { scale: 1.5, ..o }), Env::Operator(o)],
            vec![Env::Operator(Operator { phase_s: 0.4, ..o }), Env::Operator(o), wall],
        ];
        for env in lanes {
            for profile in [Profile::Table1, Profile::Constant,
                            Profile::Script { t: vec![0.0, 6.0, 12.0], x: vec![0.0, 3.0, 1.0] }] {
                let p = Plant::new(vec![joint(); 3], env.clone(), profile, Method::Rk4, 2);
                let mut sc = p.scratch();
                let (x, v) = ([4.0, 5.5, 1.05], [1.0, -2.0, 3.0]);
                for t in [1.5, 5.0, 9.3, 13.0] {
                    let mut f = [0.0; 3];
                    p.forces(&mut sc, &x, &v, t, &mut f);
                    for i in 0..3 {
                        assert_eq!(f[i], p.force(i, x[i], v[i], t), "lane {i} at {t}: {env:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn friction_and_cogging_enter_the_acceleration() {
        let j = Joint { coulomb: 0.2, cogging: 0.1, ..joint() };
        let a = accel(&j, 1.0 / j.mass, 1.0, 2.0, 0.5, 0.0);
        let by_hand = (0.5 - 0.04 * 2.0 - 0.2 - 0.1 * (2.0 * PI / 4.0).sin()) / 0.0025;
        assert!((a - by_hand).abs() < 1e-9 * by_hand.abs());
        assert_eq!(accel(&j, 1.0 / j.mass, 0.0, 0.0, 0.0, 0.0), 0.0);   // sign(0) = 0
    }

    #[test]
    fn the_sensor_quantises_filters_truncates_and_delays() {
        assert_eq!(quantize(0.25, 0.5), 0.0);         // half to even
        assert_eq!(quantize(0.75, 0.5), 1.0);
        assert_eq!(quantize(0.3, 0.5), 0.5);
        // a 16-bit field over ±10: every value is on a step, within one lsb below
        let lsb = 20.0 / 65535.0;
        for x in [-12.0, -3.3, 0.0, 1e-6, 7.7, 10.0] {
            let y = mit_field(x, 10.0, 16);
            let c: f64 = f64::clamp(x, -10.0, 10.0);
            assert!(y <= c + 1e-12 && y > c - lsb - 1e-12, "{x} {y}");
        }
        let s = Sensor { quantized: true, fields: false, delay_samples: 2, resolution_deg: vec![0.1],
                         alpha: vec![0.5], p_max_deg: vec![0.0], v_max_dps: vec![0.0] };
        let mut st = s.init(0, 0.0, 0.0);
        let dt = 1e-3;
        let r: Vec<(f64, f64)> = [0.12, 0.26, 0.26].iter().map(|&x| s.measure(0, &mut st, x, 0.0, dt)).collect();
        assert_eq!(r[0], (0.0, 0.0));                 // the queue's first readings
        assert_eq!(r[1], (0.0, 0.0));
        assert!((r[2].0 - 0.1).abs() < 1e-15 && (r[2].1 - 0.5 * 0.1 / dt).abs() < 1e-9);
        let exact = Sensor { quantized: false, delay_samples: 0, ..s };
        assert_eq!(exact.measure(0, &mut exact.init(0, 0.0, 0.0), 0.123, 4.0, dt), (0.123, 4.0));
    }
}
