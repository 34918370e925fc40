//! A call into the crate with no work in it: the bare loop of `teleop bench side` makes one a
//! tick (beside one Zenoh put and one try_recv), so its floor counts what crossing the Python
//! edge costs, and nothing the control step does.

use pyo3::prelude::*;

/// Two floats in, the same two out, as a tuple: the shape of a tick's call, without its work.
#[pyfunction]
pub fn floor_call(x1: f64, x2: f64) -> (f64, f64) {
    (x1, x2)
}
