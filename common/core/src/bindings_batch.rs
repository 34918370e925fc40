//! The Python edge of the batch simulator (`batch.rs`, `plant.rs`): parameters in as columns
//! (a float for every lane, or one value per lane), running sums and traces out as arrays.
//! Nothing here computes an equation.

use pyo3::buffer::PyBuffer;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyList, PyTuple};

use crate::batch::{self, Group};
use crate::bindings::{array, column, columns, PySide};
use crate::estimators::at;
use crate::plant::{self, Env, Joint, Method, Operator, Profile, Wall};

fn err(msg: String) -> PyErr {
    PyValueError::new_err(msg)
}

/// Columns of `names`, each of 1 or `n` values.
fn cols_n(py: Python<'_>, t: &Bound<'_, PyTuple>, names: &[&str], n: usize) -> PyResult<Vec<Vec<f64>>> {
    let c = columns(py, t, names.len(), "parameters")?;
    for (v, name) in c.iter().zip(names) {
        if v.len() != 1 && v.len() != n {
            return Err(err(format!("{name}: {} values for {n} lanes", v.len())));
        }
    }
    Ok(c)
}

fn ints(py: Python<'_>, x: &Bound<'_, PyAny>) -> PyResult<Vec<i64>> {
    PyBuffer::<i64>::get(x)?.to_vec(py)
}

/// True joints with their environments (`plant::Plant`): lanes [0, masters) pushed by the
/// operator, the rest by a wall each.
#[pyclass(frozen, name = "Plant", module = "common._core")]
pub(crate) struct PyPlant {
    pub(crate) p: plant::Plant,
    masters: usize,
}

#[pymethods]
impl PyPlant {
    /// `joint` (mass, damping, force_coeff, coulomb, cogging, cogging_period_deg, load) over the
    /// lanes; `operator` (stiffness, damping, target_deg, start_s, stop_s, scale, phase_s) over
    /// the masters' lanes, `wall` (position, stiffness, damping) over the others; `profile` the
    /// operator's kind, `script` its (t, x) points.
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (lanes, masters, joint, profile, script, operator, wall, method, substeps))]
    fn new(py: Python<'_>, lanes: usize, masters: usize, joint: &Bound<'_, PyTuple>, profile: &str,
           script: (Vec<f64>, Vec<f64>), operator: &Bound<'_, PyTuple>, wall: &Bound<'_, PyTuple>,
           method: &str, substeps: usize) -> PyResult<Self> {
        if masters > lanes {
            return Err(err(format!("{masters} operator lanes of {lanes}")));
        }
        let jc = cols_n(py, joint, &["mass", "damping", "force_coeff", "coulomb", "cogging",
                                     "cogging_period_deg", "load"], lanes)?;
        let oc = cols_n(py, operator, &["stiffness", "damping", "target_deg", "start_s", "stop_s",
                                        "scale", "phase_s"], masters)?;
        let wc = cols_n(py, wall, &["position", "stiffness", "damping"], lanes - masters)?;
        let joints = (0..lanes).map(|i| Joint {
            mass: at(&jc[0], i), damping: at(&jc[1], i), force_coeff: at(&jc[2], i), coulomb: at(&jc[3], i),
            cogging: at(&jc[4], i), cogging_period_deg: at(&jc[5], i), load: at(&jc[6], i),
        }).collect();
        let env = (0..lanes).map(|i| if i < masters {
            Env::Operator(Operator { stiffness: at(&oc[0], i), damping: at(&oc[1], i),
                                     target_deg: at(&oc[2], i), start_s: at(&oc[3], i),
                                     stop_s: at(&oc[4], i), scale: at(&oc[5], i), phase_s: at(&oc[6], i) })
        } else {
            let r = i - masters;
            Env::Wall(Wall { position: at(&wc[0], r), stiffness: at(&wc[1], r), damping: at(&wc[2], r) })
        }).collect();
        let profile = match profile {
            "table1" => Profile::Table1,
            "constant" => Profile::Constant,
            "script" => {
                if script.0.len() < 2 || script.0.len() != script.1.len() {
                    return Err(err("operator.script: at least two (t, x) points".into()));
                }
                Profile::Script { t: script.0, x: script.1 }
            }
            _ => Profile::None,
        };
        let method = match method {
            "rk4" => Method::Rk4,
            "euler" => Method::Euler,
            _ => return Err(err(format!("sim.integrator {method:?} is not rk4 or euler"))),
        };
        Ok(PyPlant { p: plant::Plant::new(joints, env, profile, method, substeps), masters })
    }

    #[getter]
    fn masters(&self) -> usize {
        self.masters
    }

    /// One lane's plant (a process's joint) over `periods` periods of dt from t0 under u held,
    /// on floats: the new (x, v). `held`: the operator's profile stays at t0 (the experiment's
    /// clock is not running).
    #[allow(clippy::too_many_arguments)]
    fn step1(&self, x: f64, v: f64, u: f64, t0: f64, dt: f64, periods: usize, held: bool) -> PyResult<(f64, f64)> {
        if self.p.lanes() != 1 {
            return Err(err(format!("step1 is one lane's, not {}", self.p.lanes())));
        }
        let mut sc = self.p.scratch();
        let (mut xx, mut vv) = ([x], [v]);
        let mut t = t0;
        for _ in 0..periods {
            self.p.step_with(&mut sc, &mut xx, &mut vv, &[u], t, dt, held);
            if !held {
                t += dt;                 // as the caller's clock sums its periods
            }
        }
        Ok((xx[0], vv[0]))
    }

    /// One lane's true external force and operator target (x_h; 0 on a wall) at (x, v, t).
    fn force1(&self, x: f64, v: f64, t: f64) -> (f64, f64) {
        (self.p.force(0, x, v, t), self.p.target(0, t).1)
    }

    /// Every lane over [t0, t0 + dt) with the commands `u` held: the new (x, v) arrays.
    fn step<'py>(&self, py: Python<'py>, x: &Bound<'py, PyAny>, v: &Bound<'py, PyAny>, u: &Bound<'py, PyAny>,
                 t0: f64, dt: f64) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let (mut x, mut v, u) = (self.lanes(py, x)?, self.lanes(py, v)?, self.lanes(py, u)?);
        self.p.step(&mut x, &mut v, &u, t0, dt);
        let n = x.len();
        Ok((array(py, 1, n, &x)?.get_item(0)?, array(py, 1, n, &v)?.get_item(0)?))
    }

    /// The true external force on every lane at (x, v, t), and the operator's x_h on each
    /// (0 on a wall's lane).
    fn force<'py>(&self, py: Python<'py>, x: &Bound<'py, PyAny>, v: &Bound<'py, PyAny>, t: f64)
                  -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let (x, v) = (self.lanes(py, x)?, self.lanes(py, v)?);
        let n = x.len();
        let f: Vec<f64> = (0..n).map(|i| self.p.force(i, x[i], v[i], t)).collect();
        let xh: Vec<f64> = (0..n).map(|i| self.p.target(i, t).1).collect();
        Ok((array(py, 1, n, &f)?.get_item(0)?, array(py, 1, n, &xh)?.get_item(0)?))
    }
}

impl PyPlant {
    fn lanes(&self, py: Python<'_>, x: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
        let n = self.p.lanes();
        let c = column(py, x)?;
        match c.len() {
            1 => Ok(vec![c[0]; n]),
            l if l == n => Ok(c),
            l => Err(err(format!("{l} values for {n} lanes"))),
        }
    }
}

/// One lane's sensor with its state (`plant::Sensor`): a process's simulated encoder.
#[pyclass(name = "Sensor", module = "common._core")]
struct PySensor {
    p: plant::Sensor,
    s: plant::SensorState,
}

#[pymethods]
impl PySensor {
    /// (quantized, fields, delay_samples, resolution_deg, alpha, p_max_deg, v_max_dps), and the
    /// true state it starts from.
    #[new]
    #[allow(clippy::too_many_arguments)]
    fn new(quantized: bool, fields: bool, delay_samples: usize, resolution_deg: f64, alpha: f64,
           p_max_deg: f64, v_max_dps: f64, x: f64, v: f64) -> Self {
        let p = plant::Sensor { quantized, fields, delay_samples, resolution_deg: vec![resolution_deg],
                                alpha: vec![alpha], p_max_deg: vec![p_max_deg], v_max_dps: vec![v_max_dps] };
        let s = p.init(0, x, v);
        PySensor { p, s }
    }

    /// The reading of the true state (x, v) one sample of dt after the last: (position, velocity).
    fn measure(&mut self, x: f64, v: f64, dt: f64) -> (f64, f64) {
        self.p.measure(0, &mut self.s, x, v, dt)
    }
}

/// A process's simulated joints (an arm's): the lanes of a `Plant` with their true state and
/// their sensors (`plant::Sensor` with each lane's state), stepped and measured together, so a
/// tick is one call for the command and one for the truth whatever the joints. Each lane gives
/// the bits a one-lane `Plant.step1` and `Sensor.measure` give alone.
#[pyclass(name = "SimJoints", module = "common._core")]
struct PySimJoints {
    p: plant::Plant,
    sc: plant::Scratch,
    sensor: plant::Sensor,
    s: Vec<plant::SensorState>,
    x: Vec<f64>,
    v: Vec<f64>,
    y: Vec<f64>,      // the last reading: positions, then velocities
    u: Vec<f64>,      // the command held
    floats: bool,     // one joint on floats, not arrays
}

#[pymethods]
impl PySimJoints {
    /// `plant` of the joints' lanes; `sensor` (quantized, fields, delay_samples,
    /// (resolution_deg, alpha, p_max_deg, v_max_dps) over the lanes); every lane at rest at
    /// (x, v), its first reading taken one sample of dt later. `floats`: a one-lane plant's
    /// readings and truth as floats (a single-joint side's).
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (plant, sensor, x, v, dt, floats=false))]
    fn new(py: Python<'_>, plant: &PyPlant, sensor: (bool, bool, usize, Bound<'_, PyTuple>), x: f64, v: f64,
           dt: f64, floats: bool) -> PyResult<Self> {
        let n = plant.p.lanes();
        if floats && n != 1 {
            return Err(err(format!("floats are one joint's, not {n}")));
        }
        let sc = cols_n(py, &sensor.3, &["resolution_deg", "alpha", "p_max_deg", "v_max_dps"], n)?;
        let mut sc = sc.into_iter();
        let mut next = || sc.next().expect("four sensor columns");
        let sensor = plant::Sensor { quantized: sensor.0, fields: sensor.1, delay_samples: sensor.2,
                                     resolution_deg: next(), alpha: next(), p_max_deg: next(),
                                     v_max_dps: next() };
        let s = (0..n).map(|i| sensor.init(i, x, v)).collect();
        let mut j = PySimJoints { sc: plant.p.scratch(), p: plant.p.clone(), sensor, s, x: vec![x; n],
                                  v: vec![v; n], y: vec![0.0; 2 * n], u: vec![0.0; n], floats };
        j.measure(dt);
        Ok(j)
    }

    /// Every joint over `periods` periods of dt from t0 under the commands `u` held (a float
    /// for all, one per joint, or None: the last ones again), each period's state measured: the last reading, a (2,
    /// joints) array of positions and velocities. `held`: the operator's profile stays at t0.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (u, t0, dt, periods, held))]
    fn hold<'py>(&mut self, py: Python<'py>, u: Option<&Bound<'py, PyAny>>, t0: f64, dt: f64, periods: usize,
                 held: bool) -> PyResult<Bound<'py, PyAny>> {
        let n = self.p.lanes();
        if let Some(u) = u {
            self.u = match column(py, u)? {
                c if c.len() == 1 => vec![c[0]; n],
                c if c.len() == n => c,
                c => return Err(err(format!("{} commands for {n} joints", c.len()))),
            };
        }
        let mut t = t0;
        for _ in 0..periods {
            self.p.step_with(&mut self.sc, &mut self.x, &mut self.v, &self.u, t, dt, held);
            if !held {
                t += dt;                 // as the caller's clock sums its periods
            }
            self.measure(dt);
        }
        self.reading(py)
    }

    /// The last reading, as `hold` gives it ((position, velocity) on floats).
    fn reading<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        if self.floats {
            return Ok((self.y[0], self.y[1]).into_pyobject(py)?.into_any());
        }
        array(py, 2, self.p.lanes(), &self.y)
    }

    /// The true state at time t: a (4, joints) array of x, v, the external force and the
    /// operator's x_h (0 on a wall's joint); on floats a tuple of the four.
    fn truth<'py>(&mut self, py: Python<'py>, t: f64) -> PyResult<Bound<'py, PyAny>> {
        let n = self.p.lanes();
        if self.floats {
            let (x, v) = (self.x[0], self.v[0]);
            return Ok((x, v, self.p.force(0, x, v, t), self.p.target(0, t).1).into_pyobject(py)?.into_any());
        }
        let mut out = vec![0.0; 4 * n];
        out[..n].copy_from_slice(&self.x);
        out[n..2 * n].copy_from_slice(&self.v);
        self.p.forces(&mut self.sc, &self.x, &self.v, t, &mut out[2 * n..3 * n]);
        for i in 0..n {
            out[3 * n + i] = self.p.target(i, t).1;
        }
        array(py, 4, n, &out)
    }
}

impl PySimJoints {
    fn measure(&mut self, dt: f64) {
        let n = self.p.lanes();
        for i in 0..n {
            (self.y[i], self.y[n + i]) = self.sensor.measure(i, &mut self.s[i], self.x[i], self.v[i], dt);
        }
    }
}

/// A batch of runs of the experiment, both sides of each (`batch::Batch`).
#[pyclass(name = "Batch", module = "common._core")]
struct PyBatch {
    b: batch::Batch,
}

#[pymethods]
impl PyBatch {
    /// `groups`: (runs, master Side, slave Side) per estimator kind; `plant` of 2B lanes
    /// [masters | slaves]; `sensor` (quantized, fields, delay_samples, (resolution_deg, alpha,
    /// p_max_deg, v_max_dps) over the lanes); each direction of the link as a table of int64
    /// columns (n_steps × columns, row-major) and each run's column; `hp` the metrics'
    /// high-pass (b0, b1, b2, a1, a2).
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (groups, plant, sensor, dt, n_steps, new_m2s, m2s_of, new_s2m, s2m_of, ring,
                        oracle_force, fwd_delay, hp, record))]
    fn new(py: Python<'_>, groups: &Bound<'_, PyList>, plant: &PyPlant,
           sensor: (bool, bool, usize, Bound<'_, PyTuple>), dt: f64,
           n_steps: usize, new_m2s: &Bound<'_, PyAny>, m2s_of: Vec<usize>, new_s2m: &Bound<'_, PyAny>,
           s2m_of: Vec<usize>, ring: usize,
           oracle_force: bool, fwd_delay: &Bound<'_, PyAny>, hp: [f64; 5], record: bool)
           -> PyResult<Self> {
        let mut gs = Vec::new();
        for g in groups.iter() {
            let (runs, m, s): (Vec<usize>, PyRef<'_, PySide>, PyRef<'_, PySide>) = g.extract()?;
            gs.push(Group::new(runs, m.p.clone(), s.p.clone()));
        }
        let fwd: Vec<usize> = ints(py, fwd_delay)?.into_iter().map(|d| d.max(0) as usize).collect();
        let b = fwd.len();
        if plant.masters != b || plant.p.lanes() != 2 * b {
            return Err(err(format!("a plant of {} lanes, {} masters, for {b} runs", plant.p.lanes(), plant.masters)));
        }
        let sc = cols_n(py, &sensor.3, &["resolution_deg", "alpha", "p_max_deg", "v_max_dps"], 2 * b)?;
        let mut sc = sc.into_iter();
        let mut next = || sc.next().expect("four sensor columns");
        let sensor = plant::Sensor { quantized: sensor.0, fields: sensor.1, delay_samples: sensor.2,
                                     resolution_deg: next(), alpha: next(), p_max_deg: next(),
                                     v_max_dps: next() };
        let link = batch::Link { new_m2s: ints(py, new_m2s)?, m2s_of, new_s2m: ints(py, new_s2m)?,
                                 s2m_of, ring, oracle_force, m2s_cols: 0, s2m_cols: 0 };
        Ok(PyBatch { b: batch::Batch::new(gs, plant.p.clone(), sensor, dt, n_steps, link, fwd, hp, record).map_err(err)? })
    }

    /// Up to `steps` more samples, without the GIL; the samples run.
    fn run(&mut self, py: Python<'_>, steps: usize) -> usize {
        let b = &mut self.b;
        py.allow_threads(|| b.run(steps))
    }

    /// The next sample.
    #[getter]
    fn n(&self) -> usize {
        self.b.n
    }

    /// The metrics' running sums: (samples, (11, B) array of `METRIC_TOTALS` rows).
    fn totals<'py>(&self, py: Python<'py>) -> PyResult<(u64, Bound<'py, PyAny>)> {
        totals(py, &self.b.metrics)
    }

    /// The traces as a (signals × n_steps, B) array (`TRACE_SIGNALS`), or None if not kept.
    fn traces<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        match self.b.traces() {
            None => Ok(None),
            Some(t) => Ok(Some(array(py, batch::TRACE_SIGNALS.len() * self.b.n_steps, self.b.b, t)?)),
        }
    }
}

fn totals<'py>(py: Python<'py>, m: &batch::Metrics) -> PyResult<(u64, Bound<'py, PyAny>)> {
    let rows = m.totals();
    let n = rows[0].len();
    let flat: Vec<f64> = rows.concat();
    Ok((m.n, array(py, rows.len(), n, &flat)?))
}

/// The metrics' running sums over B runs fed one sample at a time from Python (a simulator
/// that is not a `Batch`, e.g. the coupled arm's).
#[pyclass(name = "Metrics", module = "common._core")]
struct PyMetrics {
    m: batch::Metrics,
}

#[pymethods]
impl PyMetrics {
    #[new]
    fn new(runs: usize, hp: [f64; 5]) -> Self {
        PyMetrics { m: batch::Metrics::new(runs, hp) }
    }

    /// One sample of every run: (xm, xs, xm_delayed, tm, ts, ufm, ufs), each a float or B values.
    #[allow(clippy::too_many_arguments)]
    fn add(&mut self, py: Python<'_>, xm: &Bound<'_, PyAny>, xs: &Bound<'_, PyAny>, xmd: &Bound<'_, PyAny>,
           tm: &Bound<'_, PyAny>, ts: &Bound<'_, PyAny>, ufm: &Bound<'_, PyAny>, ufs: &Bound<'_, PyAny>)
           -> PyResult<()> {
        let c: Vec<Vec<f64>> = [xm, xs, xmd, tm, ts, ufm, ufs].iter().map(|x| column(py, x))
            .collect::<PyResult<_>>()?;
        let b = self.m.alive.len();
        if let Some(v) = c.iter().find(|v| v.len() != 1 && v.len() != b) {
            return Err(err(format!("{} values for {b} runs", v.len())));
        }
        let c: Vec<Vec<f64>> = c.iter().map(|v| (0..b).map(|i| at(v, i)).collect()).collect();
        self.m.add(&c[0], &c[1], &c[2], &c[3], &c[4], &c[5], &c[6]);
        self.m.next();
        Ok(())
    }

    fn totals<'py>(&self, py: Python<'py>) -> PyResult<(u64, Bound<'py, PyAny>)> {
        totals(py, &self.m)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("TRACE_SIGNALS", batch::TRACE_SIGNALS.to_vec())?;
    m.add("METRIC_TOTALS", batch::TOTAL_NAMES.to_vec())?;
    m.add_class::<PyBatch>()?;
    m.add_class::<PyPlant>()?;
    m.add_class::<PySensor>()?;
    m.add_class::<PySimJoints>()?;
    m.add_class::<PyMetrics>()?;
    Ok(())
}
