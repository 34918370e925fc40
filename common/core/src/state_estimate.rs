//! The state (x1, x2) a side's estimator and law live on, from what its sensor gives
//! (`common/control/state_estimate.py`, docs/real-sensors.md): the measurement as is, a
//! Luenberger extended-state observer on the nominal model, or Levant's robust exact
//! differentiator. Each is `init(y1, y2)` and `step(state, y1, y2, u_prev, dt) -> (state, x1, x2)`.

use crate::estimators::sign;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Measured,
    Luenberger,
    Levant,
}

impl Kind {
    pub fn from_name(name: &str) -> Option<Kind> {
        match name {
            "measured" => Some(Kind::Measured),
            "luenberger" => Some(Kind::Luenberger),
            "levant" => Some(Kind::Levant),
            _ => None,
        }
    }

    /// Values in the state (the Python state's fields, in their order).
    pub fn state_len(self) -> usize {
        match self {
            Kind::Measured => 0,
            Kind::Luenberger => 3,
            Kind::Levant => 2,
        }
    }
}

/// One joint's coefficients (computed once per parameter set in Python: Ackermann's formula).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gains {
    pub a22: f64, // luenberger: v⁺ = a22 v + a23 d + b2 u
    pub a23: f64,
    pub b2: f64,
    pub l1: f64,  // luenberger: correction gains on the position innovation
    pub l2: f64,
    pub l3: f64,
    pub accel_bound: f64, // levant: L
}

pub const GAIN_NAMES: [&str; 7] = ["a22", "a23", "b2", "l1", "l2", "l3", "accel_bound"];

/// Levant (2003): λ1 = 1.5, λ0 = 1.1 for the first order.
pub const LEVANT_L1: f64 = 1.5;
pub const LEVANT_L0: f64 = 1.1;

pub type State = [f64; 3];

pub fn init(k: Kind, y1: f64, y2: f64) -> State {
    match k {
        Kind::Measured => [0.0; 3],
        Kind::Luenberger => [y1 + 0.0, y2 + 0.0, y1 * 0.0],
        Kind::Levant => [y1 + 0.0, y2 + 0.0, 0.0],
    }
}

pub fn step(k: Kind, g: &Gains, s: &State, y1: f64, y2: f64, u_prev: f64, dt: f64) -> (State, f64, f64) {
    match k {
        Kind::Measured => (*s, y1, y2),
        Kind::Luenberger => {
            // current form: predict with u[n−1], correct with y[n]
            let [x, v, d] = *s;
            let xp = x + dt * v;
            let vp = g.a22 * v + g.a23 * d + g.b2 * u_prev;
            let e = y1 - xp;
            let v1 = vp + g.l2 * e;
            ([xp + g.l1 * e, v1, d + g.l3 * e], y1, v1)
        }
        Kind::Levant => {
            let [z0, z1, _] = *s;
            let e = z0 - y1;
            let se = sign(e);
            let n0 = z0 + dt * (z1 - LEVANT_L1 * (g.accel_bound * e.abs()).powf(0.5) * se);
            let n1 = z1 - dt * LEVANT_L0 * g.accel_bound * se;
            ([n0, n1, 0.0], y1, n1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn luenberger_by_hand_and_levant_converges_on_a_ramp() {
        let g = Gains { a22: 0.9, a23: 0.5, b2: 0.2, l1: 0.5, l2: 10.0, l3: 2.0, accel_bound: 2000.0 };
        let (s, x1, x2) = step(Kind::Luenberger, &g, &[1.0, 2.0, 0.1], 1.5, 0.0, 1.0, 0.01);
        // prediction x = 1.02, v = 1.8 + 0.05 + 0.2; innovation 0.48
        assert!((s[0] - (1.02 + 0.24)).abs() < 1e-12 && (x2 - (2.05 + 4.8)).abs() < 1e-12);
        assert!((s[2] - (0.1 + 0.96)).abs() < 1e-12 && x1 == 1.5);
        // a ramp of 10 per s: the differentiator's velocity reaches it
        let mut z = init(Kind::Levant, 0.0, 0.0);
        let mut v = 0.0;
        for n in 1..2000 {
            (z, _, v) = step(Kind::Levant, &g, &z, 10.0 * n as f64 * 1e-3, 0.0, 0.0, 1e-3);
        }
        assert!((v - 10.0).abs() <= 2.3, "{v}");     // it chatters by dt λ0 L = 2.2
        assert_eq!(step(Kind::Measured, &g, &[0.0; 3], 1.0, 2.0, 0.0, 1e-3).1, 1.0);
    }
}
