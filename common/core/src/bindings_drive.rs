//! The Python edge of a simulated drive's rotor (`can_drive`): floats and tuples in and out.
//! Nothing here computes an equation.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::can_drive::{Encoder, Law, Rotor, Scale};
use crate::plant::{Joint, Method, Operator, Profile, Wall};

/// (p, v, kp, kd, t, t_max, p_zero) of `can_drive::Law`; None: no torque.
type LawArgs = Option<(f64, f64, f64, f64, f64, f64, f64)>;

fn law(l: LawArgs) -> Option<Law> {
    l.map(|(p, v, kp, kd, t, t_max, p_zero)| Law { p, v, kp, kd, t, t_max, p_zero })
}

fn profile(kind: &str, script: (Vec<f64>, Vec<f64>)) -> PyResult<Profile> {
    Ok(match kind {
        "table1" => Profile::Table1,
        "constant" => Profile::Constant,
        "script" => {
            if script.0.len() < 2 || script.0.len() != script.1.len() {
                return Err(PyValueError::new_err("operator.script: at least two (t, x) points"));
            }
            Profile::Script { t: script.0, x: script.1 }
        }
        _ => Profile::None,
    })
}

type OperatorArgs = (String, (Vec<f64>, Vec<f64>), (f64, f64, f64, f64, f64, f64, f64));

/// A simulated drive's rotor: `joint` (mass, damping, force_coeff, coulomb, cogging,
/// cogging_period_deg, load), `wall` (position, stiffness, damping) or None, `operator`
/// (profile kind, its script's (t, x), (stiffness, damping, target_deg, start_s, stop_s, scale,
/// phase_s)) or None, the integrator (`method`, `substeps`, the longest step `step_s`), the
/// driver's `scale` (direction, deg_per_rad, zero_offset_deg, nm_per_unit), the `encoder`
/// (resolution_deg, filter w rad/s) or None, and the host's clock now (`t_last`, s).
#[pyclass(name = "DriveRotor", module = "common._core")]
struct PyDriveRotor {
    r: Rotor,
}

#[pymethods]
impl PyDriveRotor {
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (joint, wall, operator, method, substeps, step_s, scale, encoder, t_last))]
    fn new(joint: (f64, f64, f64, f64, f64, f64, f64), wall: Option<(f64, f64, f64)>,
           operator: Option<OperatorArgs>, method: &str, substeps: usize, step_s: f64,
           scale: (f64, f64, f64, f64), encoder: Option<(f64, f64)>, t_last: f64) -> PyResult<Self> {
        let (mass, damping, force_coeff, coulomb, cogging, cogging_period_deg, load) = joint;
        if !(mass > 0.0) || !(step_s > 0.0) {
            return Err(PyValueError::new_err(format!(
                "a simulated drive's rotor needs a mass > 0 and a step > 0, got {mass} and {step_s}")));
        }
        let method = match method {
            "rk4" => Method::Rk4,
            "euler" => Method::Euler,
            _ => return Err(PyValueError::new_err(format!("sim.integrator {method:?} is not rk4 or euler"))),
        };
        let operator = match operator {
            None => None,
            Some((kind, script, o)) => Some((profile(&kind, script)?, Operator {
                stiffness: o.0, damping: o.1, target_deg: o.2, start_s: o.3, stop_s: o.4, scale: o.5,
                phase_s: o.6 })),
        };
        let r = Rotor::new(
            Joint { mass, damping, force_coeff, coulomb, cogging, cogging_period_deg, load },
            wall.map(|w| Wall { position: w.0, stiffness: w.1, damping: w.2 }), operator, method,
            substeps, step_s,
            Scale { direction: scale.0, deg_per_rad: scale.1, zero_offset_deg: scale.2, nm_per_unit: scale.3 },
            encoder.map(|e| Encoder { resolution_deg: e.0, w: e.1 }), t_last);
        Ok(PyDriveRotor { r })
    }

    /// Integrate up to `now` (s) under `law` (None: no torque).
    #[pyo3(signature = (now, law=None))]
    fn advance(&mut self, now: f64, law: LawArgs) {
        self.r.advance(now, self::law(law).as_ref());
    }

    /// The torque (N·m) `law` gives at the encoder's reading.
    #[pyo3(signature = (law=None))]
    fn tau_nm(&self, law: LawArgs) -> f64 {
        self.r.tau_nm(self::law(law).as_ref())
    }

    /// (p rad, v rad/s) the encoder reads.
    fn drive_state(&self) -> (f64, f64) {
        self.r.drive_state()
    }

    /// (p rad, v rad/s, τ N·m) a reply says: the position from `p_zero` wrapped into ±`half`,
    /// and `law`'s torque.
    #[pyo3(signature = (p_zero, half, law=None))]
    fn reply_state(&self, p_zero: f64, half: f64, law: LawArgs) -> (f64, f64, f64) {
        self.r.reply_state(p_zero, half, self::law(law).as_ref())
    }

    /// The first enable starts the operator's clock.
    fn start(&mut self) {
        self.r.start()
    }

    /// The truth now: (x, v, external force, force units applied under `law`, the operator's
    /// x_h or NaN, the operator profile's time).
    #[pyo3(signature = (law=None))]
    fn truth(&self, law: LawArgs) -> (f64, f64, f64, f64, f64, f64) {
        let r = &self.r;
        let (f, x_h) = r.force(r.x, r.v, r.sim_t);
        (r.x, r.v, f, r.scale.units(r.tau_nm(self::law(law).as_ref())), x_h, r.op_time(r.sim_t))
    }

    /// The external force on the rotor at (x, v) and plant time t.
    fn force(&self, x: f64, v: f64, t: f64) -> f64 {
        self.r.force(x, v, t).0
    }

    #[getter]
    fn get_x(&self) -> f64 {
        self.r.x
    }

    #[setter]
    fn set_x(&mut self, x: f64) {
        self.r.x = x;
    }

    #[getter]
    fn get_v(&self) -> f64 {
        self.r.v
    }

    #[setter]
    fn set_v(&mut self, v: f64) {
        self.r.v = v;
    }

    #[getter]
    fn get_t_last(&self) -> f64 {
        self.r.t_last
    }

    #[setter]
    fn set_t_last(&mut self, t: f64) {
        self.r.t_last = t;
    }

    #[getter]
    fn sim_t(&self) -> f64 {
        self.r.sim_t
    }

    #[getter]
    fn op_t0(&self) -> Option<f64> {
        self.r.op_t0
    }

    #[getter]
    fn enc_x(&self) -> f64 {
        self.r.enc_x
    }

    #[getter]
    fn enc_v(&self) -> f64 {
        self.r.enc_v
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyDriveRotor>()?;
    Ok(())
}
