use std::time::Instant;
use _core::coupling::{self as cp, Mode};
use _core::estimators::{self as est, Kind};
use _core::side::{self, Role, Phase};
use _core::state_estimate as se;
fn main() {
    let n = 1;
    let g = cp::Gains::from_array(&[2.0, 0.05, 1.0, 0.0, 0.5, 2.0, 0.004, 0.2, 2.0, 2.0, 200.0, 3.0, 0.5]);
    let p = side::Params {
        role: Role::Master, kind: Kind::Asmado, est: est::Params::uniform(&est::Gains::default(), n),
        mode: Mode::Plain, coupling: vec![g; n], history_size: 2, se: se::Kind::Measured,
        se_gains: vec![se::Gains { a22: 1.0, a23: 0.0, b2: 0.0, l1: 0.0, l2: 0.0, l3: 0.0, accel_bound: 2000.0 }; n],
        se_to_law: true, se_force_fed: false, u_max: vec![20.0], safe_damping: vec![0.1], hold_stiffness: vec![1.0],
        dt: 0.001, timeout_s: 0.1, ramp_s: 0.01, n,
    };
    let mut s = side::init(&p, &[0.0], &[0.0], Phase::Coupled);
    let r: [Vec<f64>; 6] = std::array::from_fn(|_| vec![0.1; n]);
    let steps: usize = std::env::args().nth(1).map_or(1_000_000, |a| a.parse().unwrap());
    let mut best = f64::MAX;
    for _ in 0..5 {
        let t0 = Instant::now();
        for _ in 0..steps { let (ns, _o) = side::step(&p, &s, &[0.1], &[0.2], Some(&r), Some(0.0), 0); s = ns; }
        best = best.min(t0.elapsed().as_secs_f64() / steps as f64 * 1e9);
    }
    println!("side::step 1 joint: {best:.0} ns");
}
