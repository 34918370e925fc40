//! The Python edge of a process's tick (`common/runtime/shell.py`): one call with what the
//! actuator and the link delivered runs the side's step (`side.rs`) and the instability guard
//! (`guard.rs`) with the GIL released, and gives back the command, the packet to publish and the
//! tick record, made here as the log and the live view take it (`common/runtime/records.py`).
//! Nothing here computes an equation.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::intern;
use pyo3::types::{PyBytes, PyDict, PyFloat, PyList, PyTuple};

use crate::bindings::{array, column, PySide, PySideState};
use crate::bindings_codec::PyWireEncoder;
use crate::estimators::at;
use crate::guard;
use crate::side;

/// A side's guard between ticks (`common.control.guard.GuardState`'s values), immutable.
#[pyclass(frozen, name = "GuardState", module = "common._core")]
pub(crate) struct PyGuardState {
    s: guard::State,
    floats: bool,
}

#[pymethods]
impl PyGuardState {
    /// (n, mean, sat, hp2, zc, sign): `GuardState`'s fields, floats or arrays over the joints.
    fn values<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let mut items: Vec<Bound<'py, PyAny>> = vec![self.s.ticks.into_pyobject(py)?.into_any()];
        let n = self.s.m.len();
        for f in 0..5 {
            let v: Vec<f64> = self.s.m.iter().map(|m| [m.mean, m.sat, m.hp2, m.zc, m.sign][f]).collect();
            items.push(if self.floats { PyFloat::new(py, v[0]).into_any() }
                       else { array(py, 1, n, &v)?.get_item(0)? });
        }
        PyTuple::new(py, items)
    }
}

/// The record's fields (`TickRecord`) that hold one value per joint, in its order, with the
/// field each comes before: x1 … x_h (6), u, u_raw, the estimator output's first 7, the remote
/// packet's 6, the mode's 3 diagnostics.
const JOINT_ROWS: usize = 6 + 2 + 7 + side::PACKET_LEN + 3;
/// The record's length, and where its fields known only after the publish are.
pub const RECORD_LEN: usize = 38;
const T_S: usize = 0;
const TX_SEQ: usize = 3;
const COMPUTE_US: usize = 35;

/// A process's tick: the side's step (a `Side`), its guard's parameters (None: no guard) and,
/// to encode the message it publishes, the link's `WireEncoder` with each phase's status flags.
#[pyclass(frozen, name = "Tick", module = "common._core")]
pub(crate) struct PyTick {
    side: Py<PySide>,
    guard: Option<guard::Params>,
    wire: Option<(Py<PyWireEncoder>, [u32; 4])>,
}

#[pymethods]
impl PyTick {
    #[new]
    #[pyo3(signature = (side, guard, encoder=None, phase_flags=(0, 0, 0, 0)))]
    fn new(side: Py<PySide>, guard: Option<(f64, i64, f64, f64, f64)>, encoder: Option<Py<PyWireEncoder>>,
           phase_flags: (u32, u32, u32, u32)) -> Self {
        let guard = guard.map(|g| guard::Params { a: g.0, arm_ticks: g.1, u_max: g.2,
                                                  saturation_fraction: g.3, oscillation_fraction: g.4 });
        let (a, b, c, d) = phase_flags;
        PyTick { side, guard, wire: encoder.map(|e| (e, [a, b, c, d])) }
    }

    /// The guard before the first tick (`guard_init`).
    fn guard_init(&self) -> PyGuardState {
        let side = self.side.get();
        PyGuardState { s: guard::State::new(side.p.n), floats: side.floats }
    }

    /// One tick: (state, guard state, u, packet, message, event, tripped, record). `u` the
    /// applied command, `packet` this sample's 6 values to publish (floats, or rows over the
    /// joints), `message` their wire bytes when `header` is given (the link's `wire_header`;
    /// `flags` the status bits beside the new phase's), else None; `tripped` whether the guard
    /// stops the side (its reason is the caller's to word), `record` the `TickRecord`'s 38
    /// values as a list, its `t_s`, `tx_seq` and `compute_us` left for the caller (known after
    /// the publish and the event). `truth` the actuator's dict (x, v, f_ext and x_h if it has
    /// one) or None; `rx` the link's `Received` or None; `playout` the link's buffer (its
    /// `late` and `behind`); the rest goes to the record as given.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (s, g, x1, x2, truth, rx, missed, n, newest_seq, playout, lateness_us,
                        deadline_ns, header=None, flags=0, load=None, redo=None))]
    fn run<'py>(&self, py: Python<'py>, s: &PySideState, g: &PyGuardState, x1: &Bound<'py, PyAny>,
                x2: &Bound<'py, PyAny>, truth: Option<&Bound<'py, PyDict>>, rx: Option<&Bound<'py, PyTuple>>,
                missed: i64, n: i64, newest_seq: i64, playout: &Bound<'py, PyAny>, lateness_us: f64,
                deadline_ns: i64, header: Option<(u64, u64, u64, u64, u64, u64, u64)>, flags: u32,
                load: Option<&Bound<'py, PyAny>>, redo: Option<&Bound<'py, PyAny>>)
                -> PyResult<(PySideState, PyGuardState, Bound<'py, PyAny>, Bound<'py, PyTuple>,
                             Option<Bound<'py, PyBytes>>, u8, bool, Bound<'py, PyList>)> {
        // a `Received`: (packet, seq, send_ns, age_s, ...)
        let (remote, remote_seq, remote_age_s) = match rx {
            None => (None, -1, None),
            Some(rx) => (Some(rx.get_item(0)?.downcast_into::<PyTuple>()?), rx.get_item(1)?.extract::<i64>()?,
                         Some(rx.get_item(3)?.extract::<f64>()?)),
        };
        let remote = remote.as_ref();
        let late: i64 = playout.getattr(intern!(py, "late"))?.extract()?;
        let behind: i64 = playout.getattr(intern!(py, "behind"))?.extract()?;
        let side = self.side.get();
        let joints = side.p.n;
        let (lc, rc) = side.load_of(py, load, redo)?;
        let r = crate::bindings::remote_of(py, remote, joints)?;
        let (c1, c2) = (side.joints_of(py, x1)?, side.joints_of(py, x2)?);
        let truth = match truth {
            None => None,
            Some(t) => {
                let mut cols = Vec::with_capacity(4);
                for k in [intern!(py, "x"), intern!(py, "v"), intern!(py, "f_ext")] {
                    let v = t.get_item(k)?.ok_or_else(|| PyValueError::new_err(format!("truth has no {k}")))?;
                    cols.push(column(py, &v)?);
                }
                cols.push(match t.get_item(intern!(py, "x_h"))? {
                    Some(v) => column(py, &v)?,
                    None => vec![f64::NAN],
                });
                Some(cols)
            }
        };
        let (p, st, gs, gp, m) = (&side.p, &s.s, &g.s, self.guard.as_ref(), missed.max(0) as u64);
        // the step and the guard touch no Python object: the log writer's and the link's
        // threads may run meanwhile
        let (new, out, gnew, tripped) = py.allow_threads(|| {
            let l = lc.as_deref().map(|now| side::Load { now, redo: rc.as_deref() });
            let (new, out) = side::step(p, st, &c1, &c2, r.as_ref(), remote_age_s, m, l.as_ref());
            let (gnew, tripped) = match gp {
                Some(gp) => guard::step(gp, gs, &out.u),
                None => (gs.clone(), false),
            };
            (new, out, gnew, tripped)
        });
        // the per-joint values: the record's rows, then the packet's
        let nan = [f64::NAN];
        let tr: Vec<&[f64]> = match &truth {
            Some(t) => t.iter().map(|c| c.as_slice()).collect(),
            None => vec![&nan; 4],
        };
        let remote_cols: Vec<&[f64]> = match &r {
            Some(a) => a.iter().map(|c| c.as_slice()).collect(),
            None => vec![&nan; side::PACKET_LEN],
        };
        let est_rows: Vec<Vec<f64>> = (0..7).map(|k| out.est.iter().map(|o| o.to_array()[k]).collect()).collect();
        let mut cols: Vec<&[f64]> = Vec::with_capacity(JOINT_ROWS + side::PACKET_LEN);
        cols.extend([c1.as_slice(), c2.as_slice()]);
        cols.extend(tr);
        cols.extend([out.u.as_slice(), out.u_raw.as_slice()]);
        cols.extend(est_rows.iter().map(|v| v.as_slice()));
        cols.extend(remote_cols);
        cols.extend(out.diag.iter().map(|v| v.as_slice()));
        cols.extend(out.packet.iter().map(|v| v.as_slice()));
        let rows: Vec<Bound<'py, PyAny>> = if side.floats {
            cols.iter().map(|c| PyFloat::new(py, c[0]).into_any()).collect()
        } else {
            let mut flat = Vec::with_capacity(cols.len() * joints);
            for c in &cols {
                flat.extend((0..joints).map(|i| at(c, i)));
            }
            // one array, its rows views (contiguous, as the log's encoder needs)
            let a = array(py, cols.len(), joints, &flat)?;
            (0..cols.len()).map(|k| a.get_item(k)).collect::<PyResult<_>>()?
        };
        let (joint, packet) = rows.split_at(JOINT_ROWS);
        let int = |v: i64| -> PyResult<Bound<'py, PyAny>> { Ok(v.into_pyobject(py)?.into_any()) };
        let float = |v: f64| PyFloat::new(py, v).into_any();
        let mut rec: Vec<Bound<'py, PyAny>> = Vec::with_capacity(RECORD_LEN);
        rec.extend([float(-1.0), int(n)?, int(missed)?, int(-1)?]);
        rec.extend_from_slice(&joint[..6 + 2 + 7]);                 // x1 … chi
        rec.extend_from_slice(&joint[15..15 + side::PACKET_LEN]);   // the remote packet
        rec.extend([int(remote_seq)?, float(remote_age_s.unwrap_or(f64::NAN)), int(newest_seq)?,
                    int(late)?, int(behind)?, float(new.gain), int(new.phase as i64)?]);
        rec.extend_from_slice(&joint[15 + side::PACKET_LEN..]);     // the diagnostics
        rec.extend([float(0.0), float(lateness_us), int(deadline_ns)?]);
        debug_assert_eq!(rec.len(), RECORD_LEN);
        let u = joint[6].clone();
        let event = out.event as u8;
        let message = match (&self.wire, header) {
            (Some((enc, phase_flags)), Some(h)) => {
                let values: Vec<f64> = out.packet.iter().flat_map(|c| c.iter().copied()).collect();
                let data = enc.get().encode_values(h.0, h.1, h.2, h.3, h.4, flags | phase_flags[new.phase as usize],
                                                   h.5, h.6, &values)?;
                Some(PyBytes::new(py, &data))
            }
            _ => None,
        };
        Ok((side.state(new), PyGuardState { s: gnew, floats: side.floats }, u,
            PyTuple::new(py, packet)?, message, event, tripped, PyList::new(py, rec)?))
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyTick>()?;
    m.add_class::<PyGuardState>()?;
    m.add("TICK_RECORD_LEN", RECORD_LEN)?;
    m.add("TICK_T_S", T_S)?;
    m.add("TICK_TX_SEQ", TX_SEQ)?;
    m.add("TICK_COMPUTE_US", COMPUTE_US)?;
    Ok(())
}
