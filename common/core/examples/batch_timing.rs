use std::time::Instant;
use _core::coupling::{self as cp, Mode};
use _core::estimators::{self as est, Kind};
use _core::side::{self, Role, Phase};
use _core::state_estimate as se;
use _core::plant::*;
use _core::batch::*;

fn side_params(role: Role, n: usize) -> side::Params {
    let g = cp::Gains::from_array(&[2.0, 0.05, 1.0, 0.0, 0.5, 2.0, 0.004, 0.2, 2.0, 2.0, 200.0, 3.0, 0.5]);
    side::Params {
        role, kind: Kind::Asmado, est: est::Params::uniform(&est::Gains::default(), n),
        mode: Mode::Plain, coupling: vec![g; n], history_size: 2, se: se::Kind::Measured,
        se_gains: vec![se::Gains { a22: 1.0, a23: 0.0, b2: 0.0, l1: 0.0, l2: 0.0, l3: 0.0, accel_bound: 2000.0 }; n],
        se_to_law: true, se_force_fed: false, u_max: vec![20.0], safe_damping: vec![0.1], hold_stiffness: vec![1.0],
        dt: 0.001, timeout_s: f64::INFINITY, ramp_s: 0.01, n,
    }
}

fn main() {
    let b = 128usize;
    let only_batch = std::env::args().nth(1).is_some();
    let steps = if only_batch { 2000 } else { 14000 };
    let joint = Joint { mass: 0.0025, damping: 0.04, force_coeff: 1.0, coulomb: 0.0, cogging: 0.0, cogging_period_deg: 4.0, load: 0.0 };
    let op = Operator { stiffness: 0.1, damping: 0.001, target_deg: 0.0, start_s: 0.0, stop_s: 0.0, scale: 1.0, phase_s: 0.0 };
    let wall = Wall { position: 5.0, stiffness: 0.5, damping: 0.001 };
    let env: Vec<Env> = (0..2 * b).map(|i| if i < b { Env::Operator(op) } else { Env::Wall(wall) }).collect();
    let plant = Plant::new(vec![joint; 2 * b], env, Profile::Table1, Method::Rk4, 2);
    if only_batch {
        let sensor = Sensor { quantized: false, fields: false, delay_samples: 0, resolution_deg: vec![1.0], alpha: vec![1.0], p_max_deg: vec![0.0], v_max_dps: vec![0.0] };
        let table: Vec<i64> = (0..steps as i64).collect();
        let link = Link { new_m2s: table.clone(), m2s_of: vec![0; b], new_s2m: table, s2m_of: vec![0; b], ring: 1, oracle_force: false, m2s_cols: 0, s2m_cols: 0 };
        let grp = Group::new((0..b).collect(), side_params(Role::Master, b), side_params(Role::Slave, b));
        let mut bt = Batch::new(vec![grp], plant.clone(), sensor, 0.001, steps, link, vec![0; b], [1.0, -2.0, 1.0, 0.0, 0.0], false).unwrap();
        bt.run(steps);
        return;
    }
    // side step alone
    let p = side_params(Role::Master, b);
    let mut s = side::init(&p, &vec![0.0; b], &vec![0.0; b], Phase::Coupled);
    let r: [Vec<f64>; 6] = std::array::from_fn(|_| vec![0.1; b]);
    let x1 = vec![0.1; b]; let x2 = vec![0.2; b];
    let t0 = Instant::now();
    for _ in 0..steps { let (ns, _) = side::step(&p, &s, &x1, &x2, Some(&r), Some(0.0), 0); s = ns; }
    let dt_side = t0.elapsed().as_secs_f64();
    // estimator alone
    let g = est::Gains::default();
    let mut st = vec![est::init(Kind::Asmado, &g, 0.0, 0.0); b];
    let t0 = Instant::now();
    for _ in 0..steps { for i in 0..b { let o = est::output(Kind::Asmado, &g, &st[i], 0.1, 0.2); st[i] = est::update(Kind::Asmado, &g, &st[i], &o, 0.1, 0.2, 0.05, 0.001); } }
    let dt_est = t0.elapsed().as_secs_f64();
    // plant alone
    let mut x = vec![0.0; 2*b]; let mut v = vec![0.0; 2*b]; let u = vec![0.01; 2*b];
    let t0 = Instant::now();
    for n in 0..steps { plant.step(&mut x, &mut v, &u, n as f64 * 1e-3, 1e-3); }
    let dt_plant = t0.elapsed().as_secs_f64();
    // whole batch
    let sensor = Sensor { quantized: false, fields: false, delay_samples: 0, resolution_deg: vec![1.0], alpha: vec![1.0], p_max_deg: vec![0.0], v_max_dps: vec![0.0] };
    let table: Vec<i64> = (0..steps as i64).collect();
    let link = Link { new_m2s: table.clone(), m2s_of: vec![0; b], new_s2m: table, s2m_of: vec![0; b], ring: 1, oracle_force: false, m2s_cols: 0, s2m_cols: 0 };
    let grp = Group::new((0..b).collect(), side_params(Role::Master, b), side_params(Role::Slave, b));
    let mut bt = Batch::new(vec![grp], plant.clone(), sensor, 0.001, steps, link, vec![0; b], [1.0, -2.0, 1.0, 0.0, 0.0], false).unwrap();
    let t0 = Instant::now();
    bt.run(steps);
    let dt_batch = t0.elapsed().as_secs_f64();
    let rs = (b * steps) as f64;
    println!("per run-sample ns: side(one side) {:.1} est {:.1} plant(2 lanes) {:.1} batch {:.1}  => batch sim-s/s one core {:.0}",
             dt_side / rs * 1e9, dt_est / rs * 1e9, dt_plant / rs * 1e9, dt_batch / rs * 1e9, (b as f64 * steps as f64 * 1e-3) / dt_batch);
}
