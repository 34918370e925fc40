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
#[derive(Clone, Debug)]
pub struct Plant {
    pub joints: Vec<Joint>,
    pub env: Vec<Env>,
    pub profile: Profile,
    pub method: Method,
    pub substeps: usize,
    inv_m: Vec<f64>,
}

impl Plant {
    pub fn new(joints: Vec<Joint>, env: Vec<Env>, profile: Profile, method: Method, substeps: usize)
               -> Plant {
        let inv_m = joints.iter().map(|j| 1.0 / j.mass).collect();
        Plant { joints, env, profile, method, substeps: substeps.max(1), inv_m }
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

    /// Lane `i` over [t0, t0 + dt) under the command u held: the new (x, v).
    pub fn step_lane(&self, i: usize, x: f64, v: f64, u: f64, t0: f64, dt: f64) -> (f64, f64) {
        let (j, inv_m, env) = (&self.joints[i], self.inv_m[i], &self.env[i]);
        let ku = j.force_coeff * u;
        let h = dt / self.substeps as f64;
        let (mut x, mut v, mut t) = (x, v, t0);
        let tg = |t: f64| match env {
            Env::Operator(o) => operator_target(&self.profile, o, t),
            Env::Wall(_) => (false, 0.0),
        };
        let a = |x: f64, v: f64, target: (bool, f64)| accel(j, inv_m, x, v, ku, env_force(env, target, x, v));
        // the end of one sub-step is the start of the next: its target is asked once
        let mut start = tg(t);
        for _ in 0..self.substeps {
            match self.method {
                Method::Rk4 => {
                    let mid = tg(t + 0.5 * h);
                    let end = tg(t + h);
                    let a1 = a(x, v, start);
                    let vb = v + (0.5 * h) * a1;
                    let a2 = a(x + (0.5 * h) * v, vb, mid);
                    let vc = v + (0.5 * h) * a2;
                    let a3 = a(x + (0.5 * h) * vb, vc, mid);
                    let vd = v + h * a3;
                    let a4 = a(x + h * vc, vd, end);
                    x += (h / 6.0) * (v + 2.0 * (vb + vc) + vd);
                    v += (h / 6.0) * (a1 + 2.0 * (a2 + a3) + a4);
                    t += h;
                    start = end;                 // the same sum: the same time
                }
                Method::Euler => {
                    v += h * a(x, v, start);
                    x += h * v;
                    t += h;
                    start = tg(t);
                }
            }
        }
        (x, v)
    }

    /// Every lane over one period, in place.
    pub fn step(&self, x: &mut [f64], v: &mut [f64], u: &[f64], t0: f64, dt: f64) {
        for i in 0..self.lanes() {
            (x[i], v[i]) = self.step_lane(i, x[i], v[i], u[i], t0, dt);
        }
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

    /// (measured position, measured velocity) from the true state; the state moves on.
    pub fn measure(&self, i: usize, s: &mut SensorState, x: f64, v: f64, dt: f64) -> (f64, f64) {
        if !self.quantized && !self.fields && self.delay_samples == 0 {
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
