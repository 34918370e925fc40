//! The batch simulator's loop: B runs of the paper's experiment, both sides of each, advanced
//! together one control sample at a time (`sim/batch/experiment.py` builds it from configs).
//!
//! Per sample n, for every run:
//! 1. the sensor reads the true plant (`plant::Sensor`);
//! 2. each side's stage one (`side::output_into`): estimator output and the packet of sample n;
//! 3. the link: each side takes the newest packet it has *received*, from the tables of the
//!    drawn delays and losses (`new_m2s`, `new_s2m`: the sample of the newest packet held at
//!    each sample, −1 none yet), so at zero delay the other side's packet of the same sample;
//! 4. each side's stage two (`side::command_into`), with that packet;
//! 5. the metrics on the true states and forces at n (`Metrics`), and the traces if kept;
//! 6. the true plants over [t_n, t_n+1) with the commands held (`plant::Plant`).
//!
//! The runs of one estimator kind are one `Group`: a master and a slave `side::Params` whose
//! joints are the group's runs (the simulated link never times out, so every run stays coupled
//! and the one supervisor of a side is every run's). The plant's lanes are stacked
//! [masters | slaves], lane r the master of run r and lane B + r its slave.

use crate::plant::{self, Plant, Sensor, SensorState};
use crate::side::{self, Phase, PACKET_LEN};

/// 1 rad in degrees: a run whose state leaves it is unstable.
pub const DEG_BOUND: f64 = 180.0 / std::f64::consts::PI;

/// The metrics' running sums of B runs, one sample at a time (`sim/batch/metrics.py` turns
/// them into the spec's metrics).
#[derive(Clone, Debug)]
pub struct Metrics {
    pub n: u64,
    pub alive: Vec<bool>,
    pub max_sync: Vec<f64>,
    pub ss_sync: Vec<f64>,
    pub max_comp: Vec<f64>,
    pub ss_comp: Vec<f64>,
    pub max_res: Vec<f64>,
    pub ss_res: Vec<f64>,
    pub ss_fe_m: Vec<f64>,
    pub ss_fe_s: Vec<f64>,
    pub tv: Vec<f64>,
    pub ss_hp: Vec<f64>,
    prev_uf: Vec<f64>,
    hp: [f64; 5], // the high-pass's (b0, b1, b2, a1, a2)
    hx: [Vec<f64>; 4], // its (x1, x2, y1, y2) of each run
}

/// Names of `Metrics::totals`' rows, in order.
pub const TOTAL_NAMES: [&str; 11] = ["max_sync", "ss_sync", "max_comp", "ss_comp", "max_res", "ss_res",
                                     "ss_fe_m", "ss_fe_s", "tv", "ss_hp", "alive"];

#[inline]
fn maximum(a: f64, b: f64) -> f64 {
    if a.is_nan() | b.is_nan() { f64::NAN } else if b > a { b } else { a }
}

impl Metrics {
    pub fn new(b: usize, hp: [f64; 5]) -> Metrics {
        let z = || vec![0.0; b];
        Metrics { n: 0, alive: vec![true; b], max_sync: z(), ss_sync: z(), max_comp: z(), ss_comp: z(),
                  max_res: z(), ss_res: z(), ss_fe_m: z(), ss_fe_s: z(), tv: z(), ss_hp: z(),
                  prev_uf: z(), hp, hx: std::array::from_fn(|_| z()) }
    }

    /// Every run's values at this sample as columns of B: true positions, the master's of one
    /// nominal forward delay ago, true forces and both force values; `next` ends the sample.
    /// Column by column over the runs without a branch, so the loop vectorises.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn add(&mut self, xm: &[f64], xs: &[f64], xmd: &[f64], tm: &[f64], ts: &[f64], ufm: &[f64],
               ufs: &[f64]) {
        let b = self.alive.len();
        let (xm, xs, xmd, tm, ts, ufm, ufs) = (&xm[..b], &xs[..b], &xmd[..b], &tm[..b], &ts[..b], &ufm[..b],
                                               &ufs[..b]);
        let (alive, max_sync, ss_sync) = (&mut self.alive[..b], &mut self.max_sync[..b], &mut self.ss_sync[..b]);
        let (max_comp, ss_comp) = (&mut self.max_comp[..b], &mut self.ss_comp[..b]);
        let (max_res, ss_res) = (&mut self.max_res[..b], &mut self.ss_res[..b]);
        let (ss_fe_m, ss_fe_s, tv) = (&mut self.ss_fe_m[..b], &mut self.ss_fe_s[..b], &mut self.tv[..b]);
        let (ss_hp, prev_uf) = (&mut self.ss_hp[..b], &mut self.prev_uf[..b]);
        let [hx1, hx2, hy1, hy2] = &mut self.hx;
        let (hx1, hx2, hy1, hy2) = (&mut hx1[..b], &mut hx2[..b], &mut hy1[..b], &mut hy2[..b]);
        let [b0, b1, b2, a1, a2] = self.hp;
        let later = self.n > 0;
        for i in 0..b {
            let ok = (xm[i].abs() <= DEG_BOUND) & (xs[i].abs() <= DEG_BOUND) & ufm[i].is_finite() & ufs[i].is_finite();
            let a = alive[i] & ok;
            alive[i] = a;
            // a run is cut where it first goes unstable: from there on it adds zeros
            let cut = |v: f64| if a { v } else { 0.0 };
            let (e, ec, r) = (cut((xm[i] - xs[i]).abs()), cut((xmd[i] - xs[i]).abs()), cut((tm[i] + ts[i]).abs()));
            let (fem, fes, u) = (cut(ufm[i] - tm[i]), cut(ufs[i] - ts[i]), cut(ufs[i]));
            max_sync[i] = maximum(max_sync[i], e);
            ss_sync[i] += e * e;
            max_comp[i] = maximum(max_comp[i], ec);
            ss_comp[i] += ec * ec;
            max_res[i] = maximum(max_res[i], r);
            ss_res[i] += r * r;
            ss_fe_m[i] += fem * fem;
            ss_fe_s[i] += fes * fes;
            tv[i] += if later { (u - prev_uf[i]).abs() } else { 0.0 };  // 0 + 0 at the first
            prev_uf[i] = u;
            let (x1, x2, y1, y2) = (hx1[i], hx2[i], hy1[i], hy2[i]);
            let y = b0 * u + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2;
            (hx1[i], hx2[i], hy1[i], hy2[i]) = (u, x1, y, y1);
            ss_hp[i] += y * y;
        }
    }

    pub fn next(&mut self) {
        self.n += 1;
    }

    /// The sums as rows (`TOTAL_NAMES`), `alive` as 0/1.
    pub fn totals(&self) -> Vec<Vec<f64>> {
        let mut rows = vec![self.max_sync.clone(), self.ss_sync.clone(), self.max_comp.clone(),
                            self.ss_comp.clone(), self.max_res.clone(), self.ss_res.clone(),
                            self.ss_fe_m.clone(), self.ss_fe_s.clone(), self.tv.clone(), self.ss_hp.clone()];
        rows.push(self.alive.iter().map(|&a| if a { 1.0 } else { 0.0 }).collect());
        rows
    }
}

/// The runs of one estimator kind: `runs` their indices in the batch, the sides' parameters
/// over them as joints.
#[derive(Clone, Debug)]
pub struct Group {
    pub runs: Vec<usize>,
    pub master: side::Params,
    pub slave: side::Params,
    whole: bool, // the runs are 0..B: a group's columns need no gathering
    // otherwise gathered here each sample: the measured (y1, y2) of its masters, then of its
    // slaves, and the packet columns each side holds
    ys: [Vec<f64>; 4],
    held: [[Vec<f64>; PACKET_LEN]; 2],
}

impl Group {
    pub fn new(runs: Vec<usize>, master: side::Params, slave: side::Params) -> Group {
        let cap = || Vec::with_capacity(runs.len());
        let ys = std::array::from_fn(|_| cap());
        let held = std::array::from_fn(|_| std::array::from_fn(|_| cap()));
        Group { runs, master, slave, whole: false, ys, held }
    }
}

/// A group's values of lanes `off + run`: `y`'s own slice for the whole batch, else gathered
/// into `buf`.
fn gather<'a>(whole: bool, runs: &[usize], y: &'a [f64], off: usize, buf: &'a mut Vec<f64>) -> &'a [f64] {
    if whole {
        return &y[off..off + runs.len()];
    }
    buf.clear();
    buf.extend(runs.iter().map(|&r| y[off + r]));
    buf
}

/// A group's columns of the packets a side holds (`gather` column by column).
fn gather_packet<'a>(whole: bool, runs: &[usize], held: &'a [Vec<f64>; PACKET_LEN],
                     buf: &'a mut [Vec<f64>; PACKET_LEN]) -> &'a [Vec<f64>; PACKET_LEN] {
    if whole {
        return held;
    }
    for (c, h) in buf.iter_mut().zip(held) {
        c.clear();
        c.extend(runs.iter().map(|&r| h[r]));
    }
    buf
}

/// The trace signals (`record`), in the order of `Batch::traces`' rows.
pub const TRACE_SIGNALS: [&str; 44] = [
    "t", "x_m", "v_m", "x_s", "v_s", "x1_m", "x2_m", "x1_s", "x2_s", "x_h",
    "u_m", "u_s", "uf_m", "uf_s", "f_m", "f_s", "that_m", "that_s",
    "sigma_m", "sigma_s", "phihat_m", "phihat_s", "psihat_m", "psihat_s",
    "age_m", "age_s", "uraw_m", "uraw_s",
    "rx1_m", "rx2_m", "ruf_m", "rx1_s", "rx2_s", "ruf_s", "uc_m", "uc_s", "chi_m", "chi_s",
    "energy_in_m", "energy_in_s", "energy_out_m", "energy_out_s", "dissipated_m", "dissipated_s",
];

/// The simulated link of a batch, from its tables.
#[derive(Clone, Debug)]
pub struct Link {
    // n_steps × columns: the newest master packet the slave holds at each sample, in the
    // column `m2s_of[run]` (runs of one link draw share theirs)
    pub new_m2s: Vec<i64>,
    pub m2s_of: Vec<usize>,
    pub new_s2m: Vec<i64>,
    pub s2m_of: Vec<usize>,
    pub m2s_cols: usize, // columns of each table (set by `Batch::new`)
    pub s2m_cols: usize,
    pub ring: usize,       // packets kept: more than the longest lag
    pub oracle_force: bool, // study only: each side gets the other's u_f of the same sample
}

pub struct Batch {
    pub b: usize,
    pub dt: f64,
    pub n_steps: usize,
    pub n: usize, // the next sample
    groups: Vec<Group>,
    states: Vec<(side::State, side::State)>,
    sent_buf: Vec<(Vec<side::JointOut>, Vec<side::JointOut>)>, // each group's stage one, both sides
    cmd_buf: Vec<(Vec<side::JointCmd>, Vec<side::JointCmd>)>,
    plant: Plant,
    scratch: plant::Scratch,
    sensor: Sensor,
    sensed: Vec<SensorState>,
    x: Vec<f64>,
    v: Vec<f64>,
    link: Link,
    sent: Vec<[f64; PACKET_LEN]>, // ring × 2B
    held_m: [Vec<f64>; PACKET_LEN], // what each master holds of its slave's packets, per run
    held_s: [Vec<f64>; PACKET_LEN],
    // each sample's lanes: measured state, command, force value (kept to spare allocations)
    y1: Vec<f64>,
    y2: Vec<f64>,
    u: Vec<f64>,
    uf: Vec<f64>,
    last_m: Vec<i64>,
    last_s: Vec<i64>,
    fwd_delay: Vec<usize>, // nominal forward delay (samples), for the compensated error
    xm_hist: Vec<f64>,     // the masters' true positions, rm × B
    rm: usize,             // the longest nominal forward delay + 1
    xmd: Vec<f64>,         // each master's position one nominal forward delay ago
    f: Vec<f64>,           // the lanes' true external forces
    pub metrics: Metrics,
    traces: Option<Vec<f64>>, // signals × n_steps × B
    rows: Vec<[f64; 24]>,     // each run's stage values for its traces (recording only)
}

impl Batch {
    /// `plant` and `sensor` of 2B lanes [masters | slaves].
    #[allow(clippy::too_many_arguments)]
    pub fn new(groups: Vec<Group>, plant: Plant, sensor: Sensor, dt: f64, n_steps: usize, link: Link,
               fwd_delay: Vec<usize>, hp: [f64; 5], record: bool) -> Result<Batch, String> {
        let b = fwd_delay.len();
        if plant.lanes() != 2 * b {
            return Err(format!("{} plant lanes for {b} runs: one master and one slave each", plant.lanes()));
        }
        let mut seen = vec![false; b];
        for g in &groups {
            if g.master.n != g.runs.len() || g.slave.n != g.runs.len() {
                return Err("a group's sides are over its runs".into());
            }
            for &r in &g.runs {
                if r >= b || seen[r] {
                    return Err(format!("run {r} is in no group or in two"));
                }
                seen[r] = true;
            }
        }
        if seen.iter().any(|s| !s) {
            return Err("every run belongs to a group".into());
        }
        let mut groups = groups;
        for g in groups.iter_mut() {
            g.whole = g.runs.len() == b && g.runs.iter().enumerate().all(|(j, &r)| j == r);
        }
        let mut link = link;
        (link.m2s_cols, link.s2m_cols) = (link.new_m2s.len() / n_steps.max(1), link.new_s2m.len() / n_steps.max(1));
        for (t, of) in [(&link.new_m2s, &link.m2s_of), (&link.new_s2m, &link.s2m_of)] {
            let cols = t.len() / n_steps.max(1);
            if of.len() != b || t.len() != n_steps * cols || of.iter().any(|&c| c >= cols) || link.ring == 0 {
                return Err(format!("the link's tables hold {} entries and {} runs' columns, not \
                                    {n_steps} samples of {b} runs", t.len(), of.len()));
            }
        }
        // the true plants start at rest at 0, the sides coupled on that state
        let (x, v) = (vec![0.0; 2 * b], vec![0.0; 2 * b]);
        let states = groups.iter().map(|g| {
            let z = vec![0.0; g.runs.len()];
            (side::init(&g.master, &z, &z, Phase::Coupled), side::init(&g.slave, &z, &z, Phase::Coupled))
        }).collect();
        let sensed = (0..2 * b).map(|i| sensor.init(i, x[i], v[i])).collect();
        let rm = fwd_delay.iter().copied().max().unwrap_or(0) + 1;
        Ok(Batch {
            sent_buf: groups.iter().map(|g| (Vec::with_capacity(g.runs.len()), Vec::with_capacity(g.runs.len()))).collect(),
            cmd_buf: groups.iter().map(|g| (Vec::with_capacity(g.runs.len()), Vec::with_capacity(g.runs.len()))).collect(),
            scratch: plant.scratch(),
            b, dt, n_steps, n: 0, groups, states, plant, sensor, sensed, x, v,
            sent: vec![[0.0; PACKET_LEN]; link.ring * 2 * b], link,
            held_m: std::array::from_fn(|_| vec![0.0; b]), held_s: std::array::from_fn(|_| vec![0.0; b]),
            y1: vec![0.0; 2 * b], y2: vec![0.0; 2 * b], u: vec![0.0; 2 * b], uf: vec![0.0; 2 * b],
            last_m: vec![-1; b], last_s: vec![-1; b], fwd_delay, xm_hist: vec![0.0; rm * b], rm,
            xmd: vec![0.0; b], f: vec![0.0; 2 * b],
            metrics: Metrics::new(b, hp),
            traces: record.then(|| vec![0.0; TRACE_SIGNALS.len() * n_steps * b]),
            rows: if record { vec![[0.0; 24]; b] } else { Vec::new() },
        })
    }

    pub fn traces(&self) -> Option<&[f64]> {
        self.traces.as_deref()
    }

    /// Up to `steps` more samples (never past the experiment's end); the samples run.
    #[inline(never)] // one call a chunk: a profiler's anchor (`Batch::run`)
    pub fn run(&mut self, steps: usize) -> usize {
        let todo = steps.min(self.n_steps - self.n);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above)
            unsafe { self.run_avx2(todo) };
            return todo;
        }
        for _ in 0..todo {
            self.sample();
        }
        todo
    }

    /// `todo` samples compiled for AVX2: the same IEEE operations (Rust fuses no multiply-add),
    /// the same bits, in wider registers where a loop runs over lanes.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn run_avx2(&mut self, todo: usize) {
        for _ in 0..todo {
            self.sample();
        }
    }

    #[inline(always)]
    fn sample(&mut self) {
        let (b, n, dt) = (self.b, self.n, self.dt);
        let t = n as f64 * dt;
        let (mut y1, mut y2) = (std::mem::take(&mut self.y1), std::mem::take(&mut self.y2));
        if self.sensor.exact() {
            y1.copy_from_slice(&self.x);
            y2.copy_from_slice(&self.v);
        } else {
            for i in 0..2 * b {
                (y1[i], y2[i]) = self.sensor.measure(i, &mut self.sensed[i], self.x[i], self.v[i], dt);
            }
        }
        // stage one of both sides, and the packets of sample n into the link
        let slot = (n % self.link.ring) * 2 * b;
        for ((g, (sm, ss)), (om, os)) in self.groups.iter_mut().zip(&self.states).zip(self.sent_buf.iter_mut()) {
            let (w, runs) = (g.whole, &g.runs);
            let [m1, m2, s1, s2] = &mut g.ys;
            side::output_into(&g.master, sm, gather(w, runs, &y1, 0, m1), gather(w, runs, &y2, 0, m2), 0, None, om);
            side::output_into(&g.slave, ss, gather(w, runs, &y1, b, s1), gather(w, runs, &y2, b, s2), 0, None, os);
            for (j, &r) in g.runs.iter().enumerate() {
                self.sent[slot + r] = om[j].packet;
                self.sent[slot + b + r] = os[j].packet;
            }
        }
        self.receive(n, slot);
        // stage two with what each side holds
        let mut u = std::mem::take(&mut self.u);
        let mut uf = std::mem::take(&mut self.uf);
        let tr_on = self.traces.is_some();
        let mut rows = std::mem::take(&mut self.rows);
        let groups = self.groups.iter_mut().zip(self.states.iter_mut()).zip(&self.sent_buf).zip(self.cmd_buf.iter_mut());
        for (((g, (sm, ss)), (om, os)), (cm, cs)) in groups {
            let (w, runs) = (g.whole, &g.runs);
            let [hm, hs] = &mut g.held;
            side::command_into(&g.master, sm, om, Some(gather_packet(w, runs, &self.held_m, hm)), Some(0.0), cm);
            side::command_into(&g.slave, ss, os, Some(gather_packet(w, runs, &self.held_s, hs)), Some(0.0), cs);
            for (j, &r) in g.runs.iter().enumerate() {
                let (mm, ms) = (&cm[j], &cs[j]);
                u[r] = mm.u;
                u[b + r] = ms.u;
                let (em, es) = (&om[j].out, &os[j].out);
                (uf[r], uf[b + r]) = (em.u_f, es.u_f);
                if tr_on {
                    rows[r] = [mm.u, ms.u, em.u_f, es.u_f, em.t_hat, es.t_hat, em.sigma, es.sigma,
                               em.phi_hat, es.phi_hat, em.psi_hat, es.psi_hat, mm.u_raw, ms.u_raw,
                               em.u_c, es.u_c, em.chi, es.chi, mm.diag[0], ms.diag[0],
                               mm.diag[1], ms.diag[1], mm.diag[2], ms.diag[2]];
                }
            }
        }
        self.add_metrics(t, &uf);
        self.metrics.next();
        if tr_on {
            self.record(n, t, &y1, &y2, &rows);
        }
        self.rows = rows;
        self.plant.step_with(&mut self.scratch, &mut self.x, &mut self.v, &u, t, dt, false);
        (self.y1, self.y2, self.u, self.uf) = (y1, y2, u, uf);
        self.n += 1;
    }

    /// What each side holds at sample n: the newest packet received, kept until a newer one.
    #[inline(always)]
    fn receive(&mut self, n: usize, slot: usize) {
        let (b, ring) = (self.b, self.link.ring);
        let lk = &self.link;
        let (row_s2m, row_m2s) = (&lk.new_s2m[n * lk.s2m_cols..], &lk.new_m2s[n * lk.m2s_cols..]);
        // the slot of a packet at most ring − 1 samples old, without a division per run
        let cur = n % ring;
        let slot_of = |k: i64| {
            let back = n - k as usize;
            if back <= cur { cur - back } else { cur + ring - back }
        };
        for r in 0..b {
            let k_s = row_s2m[lk.s2m_of[r]];
            if k_s > self.last_m[r] && k_s >= 0 {
                let pk = &self.sent[slot_of(k_s) * 2 * b + b + r];
                for (c, v) in self.held_m.iter_mut().zip(pk) {
                    c[r] = *v;
                }
            }
            self.last_m[r] = k_s;
            let k_m = row_m2s[lk.m2s_of[r]];
            if k_m > self.last_s[r] && k_m >= 0 {
                let pk = &self.sent[slot_of(k_m) * 2 * b + r];
                for (c, v) in self.held_s.iter_mut().zip(pk) {
                    c[r] = *v;
                }
            }
            self.last_s[r] = k_m;
            if lk.oracle_force {
                self.held_m[2][r] = self.sent[slot + b + r][2];
                self.held_s[2][r] = self.sent[slot + r][2];
            }
        }
    }

    /// The metrics of sample n at time t, `uf` the force values of the lanes.
    #[inline(always)]
    fn add_metrics(&mut self, t: f64, uf: &[f64]) {
        let (b, n, rm) = (self.b, self.n, self.rm);
        self.plant.forces(&mut self.scratch, &self.x, &self.v, t, &mut self.f);
        let (xm, xs) = self.x.split_at(b);
        let xmd: &[f64] = if rm == 1 {
            xm
        } else {
            let cur = n % rm;
            self.xm_hist[cur * b..(cur + 1) * b].copy_from_slice(xm);
            for r in 0..b {
                let back = self.fwd_delay[r].min(n);  // < rm
                self.xmd[r] = self.xm_hist[(if back <= cur { cur - back } else { cur + rm - back }) * b + r];
            }
            &self.xmd
        };
        let (fm, fs) = self.f.split_at(b);
        self.metrics.add(xm, xs, xmd, fm, fs, &uf[..b], &uf[b..]);
    }

    fn record(&mut self, n: usize, t: f64, y1: &[f64], y2: &[f64], rows: &[[f64; 24]]) {
        let (b, ns, dt) = (self.b, self.n_steps, self.dt);
        for r in 0..b {
            let (m, s) = (r, b + r);
            let [u_m, u_s, uf_m, uf_s, th_m, th_s, sg_m, sg_s, ph_m, ph_s, ps_m, ps_s, ur_m, ur_s,
                 uc_m, uc_s, chi_m, chi_s, ei_m, ei_s, eo_m, eo_s, d_m, d_s] = rows[r];
            let hm: [f64; 3] = std::array::from_fn(|k| self.held_m[k][r]);
            let hs: [f64; 3] = std::array::from_fn(|k| self.held_s[k][r]);
            let vals: [f64; TRACE_SIGNALS.len()] = [t, self.x[m], self.v[m], self.x[s], self.v[s], y1[m], y2[m], y1[s], y2[s],
                    self.plant.target(m, t).1, u_m, u_s, uf_m, uf_s,
                    self.plant.force(m, self.x[m], self.v[m], t), self.plant.force(s, self.x[s], self.v[s], t),
                    th_m, th_s, sg_m, sg_s, ph_m, ph_s, ps_m, ps_s,
                    (n as i64 - self.last_m[r]) as f64 * dt, (n as i64 - self.last_s[r]) as f64 * dt,
                    ur_m, ur_s, hm[0], hm[1], hm[2], hs[0], hs[1], hs[2], uc_m, uc_s, chi_m, chi_s,
                    ei_m, ei_s, eo_m, eo_s, d_m, d_s];
            let tr = self.traces.as_mut().expect("recording");
            for (k, v) in vals.iter().enumerate() {
                tr[(k * ns + n) * b + r] = *v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::coupling::{self as cp, Mode};
    use crate::estimators::{self as est, Kind};
    use crate::plant::{Env, Joint, Method, Operator, Profile, Wall};
    use crate::side::Role;
    use crate::state_estimate as se;

    fn side_params(role: Role, n: usize) -> side::Params {
        let g = cp::Gains::from_array(&[2.0, 0.05, 1.0, 0.0, 0.5, 2.0, 0.004, 0.2, 2.0, 2.0, 200.0,
                                        3.0, 0.5]);
        side::Params {
            role, kind: Kind::Asmado, est: est::Params::uniform(&est::Gains::default(), n),
            mode: Mode::Plain, coupling: vec![g; n], history_size: 2, se: se::Kind::Measured,
            se_gains: vec![se::Gains { a22: 1.0, a23: 0.0, b2: 0.0, l1: 0.0, l2: 0.0, l3: 0.0,
                                       accel_bound: 2000.0 }; n],
            se_to_law: true, se_force_fed: false, u_max: vec![20.0], safe_damping: vec![0.1], hold_stiffness: vec![1.0],
            dt: 0.001, timeout_s: f64::INFINITY, ramp_s: 0.01, n, load: false, load_interval: false,
        }
    }

    fn batch(b: usize, delay: i64, record: bool) -> Batch {
        let joint = Joint { mass: 0.0025, damping: 0.04, force_coeff: 1.0, coulomb: 0.0, cogging: 0.0,
                            cogging_period_deg: 4.0, load: 0.0 };
        let op = Operator { stiffness: 0.1, damping: 0.001, target_deg: 0.0, start_s: 0.0, stop_s: 0.0,
                            scale: 1.0, phase_s: 0.0 };
        let wall = Wall { position: 5.0, stiffness: 0.5, damping: 0.001 };
        let env = (0..2 * b).map(|i| if i < b { Env::Operator(op) } else { Env::Wall(wall) }).collect();
        let plant = Plant::new(vec![joint; 2 * b], env, Profile::Table1, Method::Rk4, 2);
        let sensor = Sensor { quantized: false, fields: false, delay_samples: 0, resolution_deg: vec![1.0],
                              alpha: vec![1.0], p_max_deg: vec![0.0], v_max_dps: vec![0.0] };
        let n_steps = 9000;
        let table: Vec<i64> = (0..n_steps as i64).flat_map(|n| std::iter::repeat((n - delay).max(-1)).take(b)).collect();
        let table: Vec<i64> = table.into_iter().step_by(b).collect();
        let link = Link { new_m2s: table.clone(), m2s_of: vec![0; b], new_s2m: table, s2m_of: vec![0; b],
                          ring: delay as usize + 1, oracle_force: false, m2s_cols: 0, s2m_cols: 0 };
        let g = Group::new((0..b).collect(), side_params(Role::Master, b), side_params(Role::Slave, b));
        Batch::new(vec![g], plant, sensor, 0.001, n_steps, link, vec![delay as usize; b],
                   [1.0, -2.0, 1.0, 0.0, 0.0], record).unwrap()
    }

    #[test]
    fn the_runs_of_a_batch_follow_the_operator_into_the_wall_together() {
        let mut bt = batch(2, 0, true);
        assert_eq!(bt.run(100_000), 9000);
        let tr = bt.traces().unwrap();
        let at = |sig: &str, n: usize, r: usize| {
            let k = TRACE_SIGNALS.iter().position(|s| *s == sig).unwrap();
            tr[(k * 9000 + n) * 2 + r]
        };
        // at 8 s the operator has pushed the master beyond the wall at 5°: the slave is held
        // there, the master follows the slave within a fraction of a degree
        let (xm, xs) = (at("x_m", 8000, 0), at("x_s", 8000, 0));
        assert!(xs > 5.0 && xs < 5.6 && (xm - xs).abs() < 0.5, "{xm} {xs}");
        assert!(at("f_s", 8000, 0) < 0.0 && at("f_m", 8000, 0) > 0.0);
        // identical runs stay identical; the metrics hold a stable run
        assert_eq!(at("x_s", 8999, 0), at("x_s", 8999, 1));
        assert!(bt.metrics.alive.iter().all(|&a| a) && bt.metrics.n == 9000);
        assert!(bt.metrics.max_sync[0] > 0.0 && bt.metrics.max_sync[0] < 1.0);
        // zero delay: each side used the other's packet of the same sample
        assert_eq!(at("rx1_s", 5000, 0), at("x1_m", 5000, 0));
        assert_eq!(at("age_m", 5000, 0), 0.0);
    }

    #[test]
    fn a_delayed_link_hands_over_the_packet_of_d_samples_ago() {
        let mut bt = batch(1, 20, true);
        bt.run(9000);
        let tr = bt.traces().unwrap();
        let k = |sig: &str| TRACE_SIGNALS.iter().position(|s| *s == sig).unwrap();
        let at = |sig: &str, n: usize| tr[k(sig) * 9000 + n];
        assert_eq!(at("rx1_s", 6000), at("x1_m", 5980));
        assert_eq!(at("ruf_m", 6000), at("uf_s", 5980));
        assert!((at("age_s", 6000) - 0.02).abs() < 1e-12);
        assert_eq!(at("rx1_s", 10), 0.0);              // nothing received yet
    }
}
