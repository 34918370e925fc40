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

static NUMPY: GILOnceCell<Py<PyModule>> = GILOnceCell::new();

fn numpy(py: Python<'_>) -> PyResult<&Bound<'_, PyModule>> {
    Ok(NUMPY.get_or_try_init(py, || py.import("numpy").map(|m| m.unbind()))?.bind(py))
}

/// A column from a float or a 1-D array (one value per joint).
fn column(py: Python<'_>, x: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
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

fn columns(py: Python<'_>, t: &Bound<'_, PyTuple>, len: usize, what: &str) -> PyResult<Vec<Vec<f64>>> {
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
fn array<'py>(py: Python<'py>, rows: usize, n: usize, data: &[f64]) -> PyResult<Bound<'py, PyAny>> {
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

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("ESTIMATOR_PARAM_NAMES", est::GAIN_NAMES.to_vec())?;
    m.add("KINDS", est::Kind::ALL.iter().map(|k| k.name()).collect::<Vec<_>>())?;
    m.add_class::<PyEstimatorParams>()?;
    Ok(())
}
