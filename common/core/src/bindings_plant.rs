//! The Python edge of the coupled arm's joints (`plant::arm_step`): the joints are the lanes
//! of a `Plant` (each its B, k and environment), the arm's rigid body a Python callable
//! (Pinocchio's). Nothing here computes an equation.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::bindings::{array, column};
use crate::bindings_batch::PyPlant;
use crate::plant;

/// `n` values of x for `n` joints (one value: every joint's).
fn joints(py: Python<'_>, x: &Bound<'_, PyAny>, n: usize, what: &str) -> PyResult<Vec<f64>> {
    let c = column(py, x)?;
    match c.len() {
        1 => Ok(vec![c[0]; n]),
        l if l == n => Ok(c),
        l => Err(PyValueError::new_err(format!("{what}: {l} values for an arm of {n} joints"))),
    }
}

/// The arm's joints (the lanes of `plant`) over [t0, t0 + dt) with the commands `u` held: the
/// new (x, v) arrays. `dynamics(x, v, tau)` gives the joints' accelerations (deg/s², an array)
/// at positions x, velocities v and joint forces tau (force units, arrays of the joints).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn arm_step<'py>(py: Python<'py>, plant: PyRef<'py, PyPlant>, x: &Bound<'py, PyAny>, v: &Bound<'py, PyAny>,
                 u: &Bound<'py, PyAny>, t0: f64, dt: f64, dynamics: &Bound<'py, PyAny>)
                 -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let n = plant.p.lanes();
    let (mut x, mut v, u) = (joints(py, x, n, "x")?, joints(py, v, n, "v")?, joints(py, u, n, "u")?);
    let row = |c: &[f64]| array(py, 1, n, c)?.get_item(0);
    plant::arm_step(&plant.p, &mut x, &mut v, &u, t0, dt, |x, v, tau| {
        let a = column(py, &dynamics.call1((row(x)?, row(v)?, row(tau)?))?)?;
        if a.len() != n {
            return Err(PyValueError::new_err(format!(
                "the arm's dynamics gave {} accelerations for {n} joints", a.len())));
        }
        Ok(a)
    })?;
    Ok((row(&x)?, row(&v)?))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(arm_step, m)?)?;
    Ok(())
}
