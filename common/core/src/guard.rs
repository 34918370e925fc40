//! The instability guard's running measures (`common/control/guard.py`): over a window of
//! `guard_window_s` (first-order averages, weight `a` per tick), the saturated fraction of the
//! command and the RMS of its high-passed part while it alternates. Per joint; whether the
//! measures trip, and why, is the caller's to say (the reason is text, built only on a trip).

/// Sign changes per window below which the high-passed command is not an oscillation.
pub const MIN_CROSSINGS: f64 = 4.0;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Params {
    pub a: f64,                    // averaging weight per tick: dt / window
    pub arm_ticks: i64,            // ticks before the guard may trip (one window)
    pub u_max: f64,
    pub saturation_fraction: f64,  // trip when the saturated share of the window exceeds this
    pub oscillation_fraction: f64, // trip when the oscillation measure exceeds this
}

/// One joint's measures: (mean, sat, hp2, zc, sign) of the Python `GuardState`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measures {
    pub mean: f64, // the command's average over the window
    pub sat: f64,  // saturated share of the window
    pub hp2: f64,  // mean square of the high-passed command
    pub zc: f64,   // sign changes of the high-passed command per tick
    pub sign: f64, // sign of the previous high-passed command
}

/// sign for the guard: ±1 by the sign bit for anything but zero (a NaN counts as a sign).
fn sign(x: f64) -> f64 {
    if x != 0.0 { 1.0f64.copysign(x) } else { 0.0 }
}

/// The measures after command `u`.
pub fn update(p: &Params, s: &Measures, u: f64) -> Measures {
    let a = p.a;
    let mean = s.mean + a * (u - s.mean);
    let hp = u - mean;
    let sg = sign(hp);
    let crossed = if sg * s.sign < 0.0 { 1.0 } else { 0.0 };
    let sat = if u.abs() >= p.u_max { 1.0 } else { 0.0 };
    Measures { mean, sat: s.sat + a * (sat - s.sat), hp2: s.hp2 + a * (hp * hp - s.hp2),
               zc: s.zc + a * (crossed - s.zc), sign: sg }
}

/// RMS of the high-passed command as a fraction of u_max while it alternates (else 0).
pub fn oscillation(p: &Params, s: &Measures) -> f64 {
    s.hp2.powf(0.5) / p.u_max * if s.zc / p.a >= MIN_CROSSINGS { 1.0 } else { 0.0 }
}

/// Whether a joint's measures, `ticks` after the guard's start, trip it: past a threshold once
/// armed, or not a number armed or not (compared with a threshold a NaN would pass as under).
pub fn trips(p: &Params, s: &Measures, ticks: i64) -> bool {
    if ticks < p.arm_ticks {
        return s.hp2.is_nan();
    }
    !(s.sat <= p.saturation_fraction && oscillation(p, s) <= p.oscillation_fraction)
}

/// A side's guard between ticks: the ticks seen and each joint's measures.
#[derive(Clone, Debug, PartialEq)]
pub struct State {
    pub ticks: i64,
    pub m: Vec<Measures>,
}

impl State {
    /// Before the first tick (`guard_init`): every measure zero, for `n` joints.
    pub fn new(n: usize) -> State {
        State { ticks: 0, m: vec![Measures { mean: 0.0, sat: 0.0, hp2: 0.0, zc: 0.0, sign: 0.0 }; n] }
    }
}

/// One tick on the applied command of each joint (`u`, one value per joint or one for all):
/// the next state, and whether any joint trips.
pub fn step(p: &Params, s: &State, u: &[f64]) -> (State, bool) {
    let ticks = s.ticks + 1;
    let mut tripped = false;
    let m = s.m.iter().enumerate().map(|(i, m)| {
        let next = update(p, m, if u.len() == 1 { u[0] } else { u[i] });
        tripped |= trips(p, &next, ticks);
        next
    }).collect();
    (State { ticks, m }, tripped)
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: Params = Params { a: 0.01, arm_ticks: 100, u_max: 1.0, saturation_fraction: 0.5,
                               oscillation_fraction: 0.2 };

    fn run(u: impl Fn(usize) -> f64, ticks: usize) -> (Measures, bool) {
        let mut s = Measures { mean: 0.0, sat: 0.0, hp2: 0.0, zc: 0.0, sign: 0.0 };
        let mut tripped = false;
        for n in 0..ticks {
            s = update(&P, &s, u(n));
            tripped |= trips(&P, &s, n as i64 + 1);
        }
        (s, tripped)
    }

    #[test]
    fn a_steady_push_passes_an_alternating_command_trips() {
        assert!(!run(|_| 0.8, 400).1);
        let (s, t) = run(|n| if n % 2 == 0 { 0.9 } else { -0.9 }, 400);
        assert!(t && s.zc / P.a > MIN_CROSSINGS && oscillation(&P, &s) > 0.2);
    }

    #[test]
    fn saturation_trips_once_armed_and_a_nan_at_once() {
        let (s, t) = run(|_| 1.0, 99);
        assert!(!t && s.sat > 0.5);                     // not armed yet
        assert!(run(|_| 1.0, 400).1);
        assert!(run(|n| if n == 3 { f64::NAN } else { 0.0 }, 5).1);
    }

    #[test]
    fn a_sides_step_runs_each_joint_and_trips_on_any() {
        let mut s = State::new(2);
        let mut tripped = false;
        for n in 0..400 {
            let (next, t) = step(&P, &s, &[0.1, if n % 2 == 0 { 0.9 } else { -0.9 }]);
            (s, tripped) = (next, tripped | t);
        }
        assert!(tripped && s.ticks == 400);
        assert_eq!(s.m[0], run(|_| 0.1, 400).0);                 // joint by joint as alone
        assert!(!step(&P, &State::new(3), &[0.5]).1);          // one value: every joint's
    }
}
