//! The Python edge: converts floats, tuples and numpy arrays to the plain Rust modules' types
//! and back. Nothing here computes an equation.
//!
//! Arrays cross as buffers (the buffer protocol is in the stable ABI from Python 3.11), so the
//! crate needs no numpy bindings: a column is read from any 1-D float64 buffer, and results are
//! written into arrays made by `numpy.empty`.

use pyo3::buffer::PyBuffer;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::sync::GILOnceCell;
use pyo3::types::{PyFloat, PyTuple};

use crate::estimators as est;
use crate::coupling;
use crate::guard;
use crate::side;
use crate::state_estimate;

static NUMPY: GILOnceCell<Py<PyModule>> = GILOnceCell::new();

pub(crate) fn numpy(py: Python<'_>) -> PyResult<&Bound<'_, PyModule>> {
    Ok(NUMPY.get_or_try_init(py, || py.import("numpy").map(|m| m.unbind()))?.bind(py))
}

/// A column from a float or a 1-D array (one value per joint).
pub(crate) fn column(py: Python<'_>, x: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
    if let Ok(f) = x.downcast::<PyFloat>() {
        return Ok(vec![f.value()]);
    }
    if let Ok(buf) = PyBuffer::<f64>::get(x) {
        if buf.dimensions() > 1 {
            return Err(PyValueError::new_err(format!(
                "the control core takes a value per joint (1-D), not an array of {} dimensions",
                buf.dimensions())));
        }
        return buf.to_vec(py);
    }
    if let Ok(v) = x.extract::<f64>() {
        return Ok(vec![v]);
    }
    // another dtype (bool, int): as floats
    let a = numpy(py)?.call_method1("asarray", (x, "float64"))?;
    PyBuffer::<f64>::get(&a)?.to_vec(py)
}

pub(crate) fn columns(py: Python<'_>, t: &Bound<'_, PyTuple>, len: usize, what: &str) -> PyResult<Vec<Vec<f64>>> {
    if t.len() < len {
        return Err(PyValueError::new_err(format!("{what}: {} values, not {len}", t.len())));
    }
    (0..len).map(|i| column(py, &t.get_item(i)?)).collect()
}

fn floats<const N: usize>(t: &Bound<'_, PyTuple>, len: usize, what: &str) -> PyResult<[f64; N]> {
    if t.len() < len {
        return Err(PyValueError::new_err(format!("{what}: {} values, not {len}", t.len())));
    }
    let mut v = [0.0; N];
    for (i, x) in v.iter_mut().enumerate().take(len) {
        *x = t.get_item(i)?.extract::<f64>()?;
    }
    Ok(v)
}

/// A (rows, n) float64 array holding `data` (row-major).
pub(crate) fn array<'py>(py: Python<'py>, rows: usize, n: usize, data: &[f64]) -> PyResult<Bound<'py, PyAny>> {
    let a = numpy(py)?.call_method1("empty", ((rows, n),))?;
    PyBuffer::<f64>::get(&a)?.copy_from_slice(py, data)?;
    Ok(a)
}

fn kind(k: usize) -> PyResult<est::Kind> {
    est::Kind::ALL.get(k).copied().ok_or_else(|| PyValueError::new_err(format!("no estimator {k}")))
}

fn joints(lens: impl IntoIterator<Item = usize>) -> PyResult<usize> {
    est::joints_of(lens).map_err(PyValueError::new_err)
}

/// One parameter set of the estimators (`EstimatorParams`), compiled once: each field a float
/// or one value per joint. Kinds are numbered as `KINDS`.
#[pyclass(frozen, name = "EstimatorParams", module = "common._core")]
struct PyEstimatorParams {
    p: est::Params,
}

#[pymethods]
impl PyEstimatorParams {
    #[new]
    fn new(py: Python<'_>, values: &Bound<'_, PyTuple>) -> PyResult<Self> {
        let cols = columns(py, values, est::GAIN_NAMES.len(), "estimator parameters")?;
        Ok(PyEstimatorParams { p: est::Params::from_columns(cols).map_err(PyValueError::new_err)? })
    }

    #[getter]
    fn joints(&self) -> usize {
        self.p.joints()
    }

    /// One joint on floats: the state's values.
    fn init_f<'py>(&self, py: Python<'py>, k: usize, x1: f64, x2: f64) -> PyResult<Bound<'py, PyTuple>> {
        let k = kind(k)?;
        let s = est::init(k, &self.one()?, x1, x2);
        PyTuple::new(py, &s[..k.state_len()])
    }

    /// One joint on floats: the output's values.
    fn output_f<'py>(&self, py: Python<'py>, k: usize, s: &Bound<'py, PyTuple>, x1: f64, x2: f64)
                     -> PyResult<Bound<'py, PyTuple>> {
        let k = kind(k)?;
        let sv: est::StateVec = floats(s, k.state_len(), "estimator state")?;
        PyTuple::new(py, est::output(k, &self.one()?, &sv, x1, x2).to_array())
    }

    /// One joint on floats: the next state's values.
    #[allow(clippy::too_many_arguments)]
    fn update_f<'py>(&self, py: Python<'py>, k: usize, s: &Bound<'py, PyTuple>, o: &Bound<'py, PyTuple>,
                     x1: f64, x2: f64, u: f64, dt: f64) -> PyResult<Bound<'py, PyTuple>> {
        let k = kind(k)?;
        let sv: est::StateVec = floats(s, k.state_len(), "estimator state")?;
        let ov: [f64; est::OUTPUT_LEN] = floats(o, est::OUTPUT_LEN, "estimator output")?;
        let new = est::update(k, &self.one()?, &sv, &est::Output::from_array(&ov), x1, x2, u, dt);
        PyTuple::new(py, &new[..k.state_len()])
    }

    /// N joints: the state as a (state_len, n) array.
    fn init_a<'py>(&self, py: Python<'py>, k: usize, x1: &Bound<'py, PyAny>, x2: &Bound<'py, PyAny>)
                   -> PyResult<Bound<'py, PyAny>> {
        let k = kind(k)?;
        let (x1, x2) = (column(py, x1)?, column(py, x2)?);
        let n = joints([self.p.joints(), x1.len(), x2.len()])?;
        let mut out = vec![0.0; k.state_len() * n];
        est::init_n(k, &self.p, &x1, &x2, n, &mut out);
        array(py, k.state_len(), n, &out)
    }

    /// N joints: the output as a (9, n) array.
    fn output_a<'py>(&self, py: Python<'py>, k: usize, s: &Bound<'py, PyTuple>, x1: &Bound<'py, PyAny>,
                     x2: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let k = kind(k)?;
        let sc = columns(py, s, k.state_len(), "estimator state")?;
        let (x1, x2) = (column(py, x1)?, column(py, x2)?);
        let n = joints(sc.iter().map(|c| c.len()).chain([self.p.joints(), x1.len(), x2.len()]))?;
        let mut out = vec![0.0; est::OUTPUT_LEN * n];
        est::output_n(k, &self.p, &sc, &x1, &x2, n, &mut out);
        array(py, est::OUTPUT_LEN, n, &out)
    }

    /// N joints: the next state as a (state_len, n) array.
    #[allow(clippy::too_many_arguments)]
    fn update_a<'py>(&self, py: Python<'py>, k: usize, s: &Bound<'py, PyTuple>, o: &Bound<'py, PyTuple>,
                     x1: &Bound<'py, PyAny>, x2: &Bound<'py, PyAny>, u: &Bound<'py, PyAny>, dt: f64)
                     -> PyResult<Bound<'py, PyAny>> {
        let k = kind(k)?;
        let sc = columns(py, s, k.state_len(), "estimator state")?;
        let oc = columns(py, o, est::OUTPUT_LEN, "estimator output")?;
        let (x1, x2, u) = (column(py, x1)?, column(py, x2)?, column(py, u)?);
        let lens = sc.iter().chain(oc.iter()).map(|c| c.len())
            .chain([self.p.joints(), x1.len(), x2.len(), u.len()]);
        let n = joints(lens)?;
        let mut out = vec![0.0; k.state_len() * n];
        est::update_n(k, &self.p, &sc, &oc, &x1, &x2, &u, dt, n, &mut out);
        array(py, k.state_len(), n, &out)
    }
}

impl PyEstimatorParams {
    /// The gains of a one-joint call: parameters over several joints are refused.
    fn one(&self) -> PyResult<est::Gains> {
        if self.p.joints() != 1 {
            return Err(PyValueError::new_err(format!(
                "estimator parameters of {} joints given one joint's floats", self.p.joints())));
        }
        Ok(self.p.at(0))
    }
}

/// A column of exactly `n` values (a float stands for all joints).
pub(crate) fn column_n(py: Python<'_>, x: &Bound<'_, PyAny>, n: usize, what: &str) -> PyResult<Vec<f64>> {
    let c = column(py, x)?;
    if c.len() != 1 && c.len() != n {
        return Err(PyValueError::new_err(format!("{what}: {} values for {n} joints", c.len())));
    }
    Ok(c)
}

/// A side's state, immutable: each step makes a new one (the step stays a pure function).
#[pyclass(frozen, name = "SideState", module = "common._core")]
pub(crate) struct PySideState {
    pub(crate) s: side::State,
    floats: bool,
    mode: coupling::Mode,
    obs_len: usize,
}

impl PySideState {
    fn values<'py>(&self, py: Python<'py>, v: &[f64]) -> PyResult<Bound<'py, PyAny>> {
        if self.floats { Ok(v[0].into_pyobject(py)?.into_any()) } else { array(py, 1, v.len(), v)?.get_item(0) }
    }
}

#[pymethods]
impl PySideState {
    #[getter]
    fn phase(&self) -> u8 {
        self.s.phase as u8
    }

    #[getter]
    fn gain(&self) -> f64 {
        self.s.gain
    }

    #[getter]
    fn hold_x<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.values(py, &self.s.hold_x)
    }

    /// The estimator's state values (floats, or arrays over the joints), in field order.
    #[getter]
    fn est<'py>(&self, py: Python<'py>, ) -> PyResult<Bound<'py, PyTuple>> {
        let m = self.s.est.first().map_or(0, |_| self.kind_len());
        let rows: PyResult<Vec<Bound<'py, PyAny>>> = (0..m)
            .map(|r| self.values(py, &self.s.est.iter().map(|e| e[r]).collect::<Vec<_>>()))
            .collect();
        PyTuple::new(py, rows?)
    }

    /// The state estimate's own state values (floats, or arrays over the joints).
    #[getter]
    fn obs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let rows: PyResult<Vec<Bound<'py, PyAny>>> = (0..self.obs_len)
            .map(|r| self.values(py, &self.s.obs.iter().map(|o| o[r]).collect::<Vec<_>>()))
            .collect();
        PyTuple::new(py, rows?)
    }

    /// (x1, x2, u) of the previous step, or () before the first.
    #[getter]
    fn last<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        match &self.s.last {
            None => Ok(PyTuple::empty(py)),
            Some(l) => PyTuple::new(py, [self.values(py, &l.x1)?, self.values(py, &l.x2)?,
                                         self.values(py, &l.u)?]),
        }
    }

    /// The delay mode's state values (its Python state's fields in order, nested ones
    /// flattened; floats, or arrays over the joints).
    #[getter]
    fn coupling<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let per: Vec<Vec<f64>> = self.s.coupling.iter().map(|c| c.values(self.mode)).collect();
        let m = per.first().map_or(0, |v| v.len());
        let rows: PyResult<Vec<Bound<'py, PyAny>>> =
            (0..m).map(|r| self.values(py, &per.iter().map(|v| v[r]).collect::<Vec<_>>())).collect();
        PyTuple::new(py, rows?)
    }
}

impl PySideState {
    fn kind_len(&self) -> usize {
        // the state's length is the estimator's: the longest kind is padded with zeros, so the
        // kind is kept beside it
        self.s.est_len
    }
}

/// A side's parameters for the crate's step (`side.rs`), compiled once from `SideParams`.
#[pyclass(frozen, name = "Side", module = "common._core")]
pub(crate) struct PySide {
    pub(crate) p: side::Params,
    pub(crate) floats: bool,
}

#[pymethods]
impl PySide {
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (role, kind, est, mode, coupling, history_size, state_estimate, se_gains,
                        se_to_law, u_max, safe_damping, hold_stiffness, dt, timeout_s, ramp_s,
                        joints, floats, se_force_fed=false, load=false, load_interval=false))]
    fn new(py: Python<'_>, role: &str, kind: usize, est: &PyEstimatorParams, mode: &str,
           coupling: &Bound<'_, PyTuple>, history_size: usize, state_estimate: &str,
           se_gains: &Bound<'_, PyTuple>, se_to_law: bool, u_max: &Bound<'_, PyAny>,
           safe_damping: &Bound<'_, PyAny>, hold_stiffness: &Bound<'_, PyAny>, dt: f64,
           timeout_s: f64, ramp_s: f64, joints: usize, floats: bool, se_force_fed: bool, load: bool,
           load_interval: bool) -> PyResult<Self> {
        let role = match role {
            "master" => side::Role::Master,
            "slave" => side::Role::Slave,
            _ => return Err(PyValueError::new_err(format!("no role {role:?}"))),
        };
        let n = joints.max(1);
        if est.p.joints() != 1 && est.p.joints() != n {
            return Err(PyValueError::new_err(format!(
                "estimator parameters of {} joints for a side of {n}", est.p.joints())));
        }
        if floats && n != 1 {
            return Err(PyValueError::new_err("floats are one joint's"));
        }
        let mode = coupling::Mode::from_name(mode)
            .ok_or_else(|| PyValueError::new_err(format!("no delay mode {mode:?}")))?;
        let gains = per_joint::<13>(py, coupling, &coupling::GAIN_NAMES, n)?
            .iter().map(coupling::Gains::from_array).collect();
        let se_kind = state_estimate::Kind::from_name(state_estimate)
            .ok_or_else(|| PyValueError::new_err(format!("no state estimate {state_estimate:?}")))?;
        let se_gains = per_joint::<7>(py, se_gains, &state_estimate::GAIN_NAMES, n)?
            .iter().map(|v| state_estimate::Gains { a22: v[0], a23: v[1], b2: v[2], l1: v[3],
                                                    l2: v[4], l3: v[5], accel_bound: v[6] })
            .collect();
        Ok(PySide {
            p: side::Params {
                role, kind: kind_of(kind)?, est: est.p.clone(), mode, coupling: gains,
                history_size: history_size.max(2), se: se_kind, se_gains, se_to_law, se_force_fed,
                u_max: column_n(py, u_max, n, "bilateral.u_max")?,
                safe_damping: column_n(py, safe_damping, n, "runtime.safe_damping")?,
                hold_stiffness: column_n(py, hold_stiffness, n, "runtime.hold_stiffness")?,
                dt, timeout_s, ramp_s, n, load, load_interval: load && load_interval,
            },
            floats,
        })
    }

    fn init(&self, py: Python<'_>, x1: &Bound<'_, PyAny>, x2: &Bound<'_, PyAny>, phase: u8)
            -> PyResult<PySideState> {
        let ph = side::Phase::from_index(phase).ok_or_else(|| PyValueError::new_err("no such phase"))?;
        let (x1, x2) = (self.joints_of(py, x1)?, self.joints_of(py, x2)?);
        Ok(self.state(side::init(&self.p, &x1, &x2, ph)))
    }

    fn restarted(&self, py: Python<'_>, s: &PySideState, x1: &Bound<'_, PyAny>) -> PyResult<PySideState> {
        let x1 = self.joints_of(py, x1)?;
        Ok(self.state(side::peer_restarted(&self.p, &s.s, &x1)))
    }

    /// The (x1, x2) the step lives on at this sample (the measurement through the state
    /// estimate): where a coupled arm's modelled load is evaluated before `step`.
    fn estimate<'py>(&self, py: Python<'py>, s: &PySideState, x1: &Bound<'py, PyAny>, x2: &Bound<'py, PyAny>)
                     -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let (x1, x2) = (self.joints_of(py, x1)?, self.joints_of(py, x2)?);
        let (a, b) = side::estimate(&self.p, &s.s, &x1, &x2);
        Ok((s.values(py, &a)?, s.values(py, &b)?))
    }

    /// Stage one alone: the packet this side sends for its sample, as `step` would send it (a
    /// tuple of 6 floats, or a (6, n) array over joints); for a caller that exchanges the
    /// packets of one sample before either side's command (the coupled arm's simulation).
    #[pyo3(signature = (s, x1, x2, missed=0, load=None, redo=None))]
    fn packet<'py>(&self, py: Python<'py>, s: &PySideState, x1: &Bound<'py, PyAny>, x2: &Bound<'py, PyAny>,
                   missed: i64, load: Option<&Bound<'py, PyAny>>, redo: Option<&Bound<'py, PyAny>>)
                   -> PyResult<Bound<'py, PyAny>> {
        let (x1, x2) = (self.joints_of(py, x1)?, self.joints_of(py, x2)?);
        let (lc, rc) = self.load_of(py, load, redo)?;
        let l = lc.as_deref().map(|now| side::Load { now, redo: rc.as_deref() });
        let out = side::output(&self.p, &s.s, &x1, &x2, missed.max(0) as u64, l.as_ref());
        let n = self.p.n;
        let mut flat = vec![0.0; side::PACKET_LEN * n];
        for (i, j) in out.iter().enumerate() {
            for (r, v) in j.packet.iter().enumerate() {
                flat[r * n + i] = *v;
            }
        }
        if self.floats {
            Ok(PyTuple::new(py, flat)?.into_any())
        } else {
            array(py, side::PACKET_LEN, n, &flat)
        }
    }

    /// One tick: (new state, output). On floats the output is one tuple of (u, u_raw, the
    /// packet's 6, the estimator output's 9, the 3 diagnostics, event); over joints, a (20, n)
    /// array of the same rows and the event. `load`, `redo`: a coupled arm's modelled load
    /// (`side::Load`), one value per joint; refused on a side made without one.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (s, x1, x2, remote, remote_age_s, missed, load=None, redo=None))]
    fn step<'py>(&self, py: Python<'py>, s: &PySideState, x1: &Bound<'py, PyAny>, x2: &Bound<'py, PyAny>,
                 remote: Option<&Bound<'py, PyTuple>>, remote_age_s: Option<f64>, missed: i64,
                 load: Option<&Bound<'py, PyAny>>, redo: Option<&Bound<'py, PyAny>>)
                 -> PyResult<(PySideState, Bound<'py, PyTuple>)> {
        let n = self.p.n;
        let (lc, rc) = self.load_of(py, load, redo)?;
        let r = remote_of(py, remote, n)?;
        let (x1, x2) = (self.joints_of(py, x1)?, self.joints_of(py, x2)?);
        // the step touches no Python object: the log writer's and the link's threads may run
        let (p, st, missed) = (&self.p, &s.s, missed.max(0) as u64);
        let (new, out) = py.allow_threads(|| {
            let l = lc.as_deref().map(|now| side::Load { now, redo: rc.as_deref() });
            side::step(p, st, &x1, &x2, r.as_ref(), remote_age_s, missed, l.as_ref())
        });
        let rows = 2 + side::PACKET_LEN + est::OUTPUT_LEN + 3;
        let mut flat = Vec::with_capacity(rows * n);
        flat.extend_from_slice(&out.u);
        flat.extend_from_slice(&out.u_raw);
        for c in &out.packet {
            flat.extend_from_slice(c);
        }
        for r in 0..est::OUTPUT_LEN {
            flat.extend(out.est.iter().map(|o| o.to_array()[r]));
        }
        for c in &out.diag {
            flat.extend_from_slice(c);
        }
        let ev = out.event as u8;
        let t = if self.floats {
            let mut items: Vec<Bound<'py, PyAny>> = Vec::with_capacity(rows + 1);
            for v in &flat {
                items.push(v.into_pyobject(py)?.into_any());
            }
            items.push(ev.into_pyobject(py)?.into_any());
            PyTuple::new(py, items)?
        } else {
            PyTuple::new(py, [array(py, rows, n, &flat)?, ev.into_pyobject(py)?.into_any()])?
        };
        Ok((self.state(new), t))
    }
}

impl PySide {
    pub(crate) fn joints_of(&self, py: Python<'_>, x: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
        column_n(py, x, self.p.n, "measurement")
    }

    /// The modelled load's columns (`side::Load`), each of n values; a side made with a load
    /// needs one each step, one made without refuses it.
    #[allow(clippy::type_complexity)]
    pub(crate) fn load_of(&self, py: Python<'_>, load: Option<&Bound<'_, PyAny>>, redo: Option<&Bound<'_, PyAny>>)
               -> PyResult<(Option<Vec<f64>>, Option<Vec<f64>>)> {
        let n = self.p.n;
        let col = |x: &Bound<'_, PyAny>, what: &str| -> PyResult<Vec<f64>> {
            let c = column(py, x)?;
            if c.len() != n {
                return Err(PyValueError::new_err(format!("{what}: {} values for {n} joints", c.len())));
            }
            Ok(c)
        };
        match (self.p.load, load) {
            (false, None) => Ok((None, None)),
            (false, Some(_)) => Err(PyValueError::new_err("a modelled load given to a side made without one")),
            (true, None) => Err(PyValueError::new_err("a side with a modelled load (arm.urdf) needs it each step")),
            (true, Some(l)) => Ok((Some(col(l, "modelled load")?),
                                   redo.map(|r| col(r, "modelled load (re-run)")).transpose()?)),
        }
    }

    pub(crate) fn state(&self, mut s: side::State) -> PySideState {
        s.est_len = self.p.kind.state_len();
        PySideState { s, floats: self.floats, mode: self.p.mode, obs_len: self.p.se.state_len() }
    }
}

/// A remote packet's columns (one value, or one per joint), or None.
pub(crate) fn remote_of(py: Python<'_>, remote: Option<&Bound<'_, PyTuple>>, n: usize)
                        -> PyResult<Option<[Vec<f64>; side::PACKET_LEN]>> {
    let Some(t) = remote else { return Ok(None) };
    let c = columns(py, t, side::PACKET_LEN, "remote packet")?;
    joints(c.iter().map(|v| v.len()).chain([n]))?;
    let mut a: [Vec<f64>; side::PACKET_LEN] = Default::default();
    for (d, v) in a.iter_mut().zip(c) {
        *d = v;
    }
    Ok(Some(a))
}

/// Each joint's values of parameter columns named `names`.
fn per_joint<const N: usize>(py: Python<'_>, t: &Bound<'_, PyTuple>, names: &[&str; N], n: usize)
                             -> PyResult<Vec<[f64; N]>> {
    let cols = columns(py, t, N, "parameters")?;
    for (c, name) in cols.iter().zip(names) {
        if c.len() != 1 && c.len() != n {
            return Err(PyValueError::new_err(format!("{name}: {} values for {n} joints", c.len())));
        }
    }
    Ok((0..n).map(|i| {
        let mut v = [0.0; N];
        for (k, c) in cols.iter().enumerate() {
            v[k] = est::at(c, i);
        }
        v
    }).collect())
}

/// The instability guard's tick: (its measures after command `u`, whether they trip). `params`
/// (a, arm_ticks, u_max, saturation_fraction, oscillation_fraction); `ticks` counted after this
/// one; `measures` (mean, sat, hp2, zc, sign), floats or arrays over the joints like `u`.
#[pyfunction]
fn guard_step<'py>(py: Python<'py>, params: (f64, i64, f64, f64, f64), ticks: i64,
                   measures: &Bound<'py, PyTuple>, u: &Bound<'py, PyAny>)
                   -> PyResult<(Bound<'py, PyTuple>, bool)> {
    let p = guard::Params { a: params.0, arm_ticks: params.1, u_max: params.2,
                            saturation_fraction: params.3, oscillation_fraction: params.4 };
    let cols = columns(py, measures, 5, "guard measures")?;
    let uc = column(py, u)?;
    let floats = u.downcast::<PyFloat>().is_ok()
        && (0..5).all(|i| measures.get_item(i).is_ok_and(|v| v.downcast::<PyFloat>().is_ok()));
    let n = joints(cols.iter().map(|c| c.len()).chain([uc.len()]))?;
    let mut rows = vec![0.0; 5 * n];
    let mut tripped = false;
    for i in 0..n {
        let s = guard::Measures { mean: est::at(&cols[0], i), sat: est::at(&cols[1], i),
                                  hp2: est::at(&cols[2], i), zc: est::at(&cols[3], i),
                                  sign: est::at(&cols[4], i) };
        let m = guard::update(&p, &s, est::at(&uc, i));
        tripped |= guard::trips(&p, &m, ticks);
        for (r, v) in [m.mean, m.sat, m.hp2, m.zc, m.sign].into_iter().enumerate() {
            rows[r * n + i] = v;
        }
    }
    let t = if floats {
        PyTuple::new(py, rows)?
    } else {
        let a = array(py, 5, n, &rows)?;
        PyTuple::new(py, (0..5).map(|r| a.get_item(r)).collect::<PyResult<Vec<_>>>()?)?
    };
    Ok((t, tripped))
}

fn kind_of(k: usize) -> PyResult<est::Kind> {
    kind(k)
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("ESTIMATOR_PARAM_NAMES", est::GAIN_NAMES.to_vec())?;
    m.add("KINDS", est::Kind::ALL.iter().map(|k| k.name()).collect::<Vec<_>>())?;
    m.add_class::<PyEstimatorParams>()?;
    m.add_class::<PySide>()?;
    m.add_function(wrap_pyfunction!(guard_step, m)?)?;
    m.add_class::<PySideState>()?;
    crate::bindings_batch::register(m)?;
    crate::bindings_codec::register(m)?;
    crate::bindings_law::register(m)?;
    crate::bindings_plant::register(m)?;
    crate::bindings_tick::register(m)?;
    m.add_function(wrap_pyfunction!(crate::floor::floor_call, m)?)?;
    Ok(())
}
