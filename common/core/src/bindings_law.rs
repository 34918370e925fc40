//! The Python edge of the law's pieces that run outside a side's step: a role's half of (16)
//! and the saturation (the 7-DOF arm's study loop, `sim/batch/arm_experiment.py`), the safe
//! stop's hold (`common/control/stop_hold.py`), and the instability guard's oscillation measure
//! that a trip's reason names (`common/control/guard.py`). Elementwise over floats or 1-D arrays (a column
//! of one value stands for every joint); floats in, a float out. Nothing here computes an
//! equation: they are `master.rs`, `slave.rs` and `side.rs`'s.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyFloat;

use crate::bindings::{array, column};
use crate::estimators::{at, joints_of};
use crate::guard;
use crate::side::{self, Role};
use crate::slave;

/// `f` of each joint's values of `args`, as a float (all floats) or a 1-D array.
fn elementwise<'py, const N: usize>(py: Python<'py>, args: [&Bound<'py, PyAny>; N],
                                    f: impl Fn([f64; N]) -> f64) -> PyResult<Bound<'py, PyAny>> {
    let cols = args.iter().map(|a| column(py, a)).collect::<PyResult<Vec<_>>>()?;
    let n = joints_of(cols.iter().map(|c| c.len())).map_err(PyValueError::new_err)?;
    let out: Vec<f64> = (0..n).map(|i| f(std::array::from_fn(|k| at(&cols[k], i)))).collect();
    if args.iter().all(|a| a.downcast::<PyFloat>().is_ok()) {
        return Ok(PyFloat::new(py, out[0]).into_any());
    }
    array(py, 1, n, &out)?.get_item(0)
}

/// A role's half of (16), unsaturated: (role, kp, kd, k, x1, x2, x1_remote, x2_remote,
/// uf_remote, gain).
#[pyfunction]
#[pyo3(signature = (role, kp, kd, k, x1, x2, x1_remote, x2_remote, uf_remote, gain=1.0))]
#[allow(clippy::too_many_arguments)]
fn law_half<'py>(py: Python<'py>, role: &str, kp: &Bound<'py, PyAny>, kd: &Bound<'py, PyAny>,
                 k: &Bound<'py, PyAny>, x1: &Bound<'py, PyAny>, x2: &Bound<'py, PyAny>,
                 x1_remote: &Bound<'py, PyAny>, x2_remote: &Bound<'py, PyAny>,
                 uf_remote: &Bound<'py, PyAny>, gain: f64) -> PyResult<Bound<'py, PyAny>> {
    let role = match role {
        "master" => Role::Master,
        "slave" => Role::Slave,
        _ => return Err(PyValueError::new_err(format!("no role {role:?}"))),
    };
    elementwise(py, [kp, kd, k, x1, x2, x1_remote, x2_remote, uf_remote],
                |[kp, kd, k, x1, x2, x1r, x2r, ufr]| side::half(role, kp, kd, k, x1, x2, x1r, x2r, ufr, gain))
}

/// The command clipped to ±u_max.
#[pyfunction]
fn saturate<'py>(py: Python<'py>, u: &Bound<'py, PyAny>, u_max: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    elementwise(py, [u, u_max], |[u, m]| side::saturate(u, m))
}

/// The safe stop's hold, for both roles: the slave's safe behaviour (a spring toward the held
/// position and a damper), saturated.
#[pyfunction]
fn hold_command<'py>(py: Python<'py>, hold_x: &Bound<'py, PyAny>, stiffness: &Bound<'py, PyAny>,
                     damping: &Bound<'py, PyAny>, u_max: &Bound<'py, PyAny>, x1: &Bound<'py, PyAny>,
                     x2: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    elementwise(py, [hold_x, stiffness, damping, u_max, x1, x2], |[h, ks, d, m, x1, x2]| {
        side::saturate(slave::safe(d, ks, x1, x2, h), m)
    })
}

/// The guard's oscillation measure (`guard::oscillation`) of measures (hp2, zc) at averaging
/// weight `a` and `u_max`.
#[pyfunction]
fn guard_oscillation<'py>(py: Python<'py>, a: f64, u_max: f64, hp2: &Bound<'py, PyAny>,
                          zc: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    elementwise(py, [hp2, zc], |[hp2, zc]| {
        let p = guard::Params { a, arm_ticks: 0, u_max, saturation_fraction: 0.0, oscillation_fraction: 0.0 };
        guard::oscillation(&p, &guard::Measures { mean: 0.0, sat: 0.0, hp2, zc, sign: 0.0 })
    })
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(law_half, m)?)?;
    m.add_function(wrap_pyfunction!(saturate, m)?)?;
    m.add_function(wrap_pyfunction!(hold_command, m)?)?;
    m.add_function(wrap_pyfunction!(guard_oscillation, m)?)?;
    Ok(())
}
