//! The Python edge of the codecs: the CAN frames (`can_mit`, `can_odrive`) and the wire message
//! (`wire`). Bytes and floats in, bytes and tuples out; nothing here computes a field.
//!
//! These calls take well under a microsecond each, so they keep the GIL: releasing it would let
//! another thread (the log writer, Zenoh's) take it mid-tick and make the caller wait for it back.

use std::borrow::Cow;

use pyo3::exceptions::{PyOverflowError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::GILOnceCell;
use pyo3::types::{PyBytes, PyDict, PyFloat, PyString, PyTuple, PyType};

use crate::bindings::{array, column, column_n, numpy};
use crate::can_mit as mit;
use crate::can_odrive as od;
use crate::wire;

/// The bytes of a `bytes` (borrowed) or of any buffer of bytes (`bytearray`, `memoryview`).
fn bytes_of<'a>(x: &'a Bound<'_, PyAny>) -> PyResult<Cow<'a, [u8]>> {
    if let Ok(b) = x.downcast::<PyBytes>() {
        return Ok(Cow::Borrowed(b.as_bytes()));
    }
    match pyo3::buffer::PyBuffer::<u8>::get(x) {
        Ok(buf) => Ok(Cow::Owned(buf.to_vec(x.py())?)),
        Err(_) => Err(PyTypeError::new_err(format!(
            "frame data must be bytes, not {}", x.get_type().name()?))),
    }
}

static TUPLE_NEW: GILOnceCell<PyObject> = GILOnceCell::new();

/// A tuple subclass (a NamedTuple) built without running its Python `__new__`, as its `_make`
/// does.
fn make<'py>(ty: &Bound<'py, PyType>, items: Bound<'py, PyTuple>) -> PyResult<Bound<'py, PyAny>> {
    let py = ty.py();
    let new = TUPLE_NEW.get_or_try_init(py, || {
        py.get_type::<PyTuple>().getattr("__new__").map(|f| f.unbind())
    })?;
    new.bind(py).call1((ty, items))
}

// -- MIT ---------------------------------------------------------------------------------------

fn byte0(name: &str) -> PyResult<mit::Byte0> {
    match name {
        "id" => Ok(mit::Byte0::Id),
        "status_id" => Ok(mit::Byte0::StatusId),
        _ => Err(PyValueError::new_err(format!("MIT reply byte 0 {name:?} is not 'id' or 'status_id'"))),
    }
}

fn tail(name: &str) -> PyResult<mit::Tail> {
    match name {
        "none" => Ok(mit::Tail::None),
        "temp_err" => Ok(mit::Tail::TempErr),
        "temps" => Ok(mit::Tail::Temps),
        _ => Err(PyValueError::new_err(format!(
            "MIT reply tail {name:?} is not 'none', 'temp_err' or 'temps'"))),
    }
}

fn rounding(name: &str) -> PyResult<mit::Rounding> {
    mit::Rounding::from_name(name).ok_or_else(|| PyValueError::new_err(format!(
        "torque rounding {name:?} is not 'truncate', 'nearest' or 'dither'")))
}

fn not_nan(values: &[f64]) -> PyResult<()> {
    if values.iter().any(|v| v.is_nan()) {
        return Err(PyValueError::new_err("cannot pack NaN into an MIT frame"));
    }
    Ok(())
}

/// One MIT drive's ranges (`MitLimits`), and the types its decoded commands and replies are
/// returned as (`MitCommand`, `MitFeedback`).
#[pyclass(frozen, name = "MitCodec", module = "common._core")]
struct PyMitCodec {
    lim: mit::Limits,
    command_type: Py<PyType>,
    feedback_type: Py<PyType>,
}

#[pymethods]
impl PyMitCodec {
    #[new]
    fn new(p_max: f64, v_max: f64, t_max: f64, kp_max: f64, kd_max: f64, command_type: Py<PyType>,
           feedback_type: Py<PyType>) -> Self {
        PyMitCodec { lim: mit::Limits { p_max, v_max, t_max, kp_max, kd_max }, command_type, feedback_type }
    }

    /// What `pickle` and `copy` rebuild it from.
    fn __getnewargs__(&self, py: Python<'_>) -> (f64, f64, f64, f64, f64, Py<PyType>, Py<PyType>) {
        let l = self.lim;
        (l.p_max, l.v_max, l.t_max, l.kp_max, l.kd_max, self.command_type.clone_ref(py),
         self.feedback_type.clone_ref(py))
    }

    /// The 8 data bytes of a command (p, v, kp, kd, t).
    fn pack_command<'py>(&self, py: Python<'py>, p: f64, v: f64, kp: f64, kd: f64, t: f64)
                         -> PyResult<Bound<'py, PyBytes>> {
        let c = [p, v, kp, kd, t];
        not_nan(&c)?;
        Ok(PyBytes::new(py, &mit::pack_command(&self.lim, &c)))
    }

    /// A command's bytes back to its values, as the command type.
    fn unpack_command<'py>(&self, py: Python<'py>, data: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let d = bytes_of(data)?;
        let d: &[u8; 8] = d.as_ref().try_into().map_err(|_| PyValueError::new_err(format!(
            "an MIT command has 8 data bytes, got {}", d.len())))?;
        make(self.command_type.bind(py), PyTuple::new(py, mit::unpack_command(&self.lim, d))?)
    }

    /// (torque to put in the frame, new residual): `torque_command` without the packing.
    fn torque_to_send(&self, t_nm: f64, rounding: &str, residual: f64) -> PyResult<(f64, f64)> {
        Ok(mit::torque_to_send(&self.lim, t_nm, self::rounding(rounding)?, residual))
    }

    /// (a pure torque command's 8 bytes, new residual) for `t_nm` under `rounding`: a torque
    /// joint's tick.
    fn torque_command<'py>(&self, py: Python<'py>, t_nm: f64, rounding: &str, residual: f64)
                           -> PyResult<(Bound<'py, PyBytes>, f64)> {
        not_nan(&[t_nm, residual])?;
        let (d, r) = mit::torque_command(&self.lim, t_nm, self::rounding(rounding)?, residual);
        Ok((PyBytes::new(py, &d), r))
    }

    /// A reply's bytes (what the simulated drive sends), framed as `byte0` and `tail` say.
    #[allow(clippy::too_many_arguments)]
    fn pack_reply<'py>(&self, py: Python<'py>, byte0: &str, tail: &str, motor_id: u32, p: f64, v: f64,
                       t: f64, status: u32, temperature_c: f64, temperature2_c: f64, error: u32,
                       dlc: usize) -> PyResult<Bound<'py, PyBytes>> {
        not_nan(&[p, v, t])?;
        let (d, n) = mit::pack_reply(&self.lim, self::byte0(byte0)?, self::tail(tail)?, motor_id, p, v,
                                     t, status, temperature_c, temperature2_c, error, dlc);
        Ok(PyBytes::new(py, &d[..n]))
    }

    /// A 6- or 8-byte reply as the feedback type; ValueError for another length.
    fn unpack_reply<'py>(&self, py: Python<'py>, data: &Bound<'py, PyAny>, byte0: &str, tail: &str)
                         -> PyResult<Bound<'py, PyAny>> {
        let d = bytes_of(data)?;
        let r = mit::unpack_reply(&self.lim, self::byte0(byte0)?, self::tail(tail)?, &d).map_err(|n| {
            PyValueError::new_err(format!("MIT reply must have 6 or 8 data bytes, got {n}"))
        })?;
        let items = (r.motor_id, r.status, r.p, r.v, r.t, r.temperature_c, r.temperature2_c, r.error)
            .into_pyobject(py)?;
        make(self.feedback_type.bind(py), items)
    }
}

/// One motor's receive side (`can_mit::Receiver`) and the unwrapping of its position: what a
/// driver makes of each frame, in one call.
#[pyclass(name = "MitReceiver", module = "common._core")]
struct PyMitReceiver {
    rx: mit::Receiver,
    unwrap: Option<mit::Unwrap>,
    feedback_type: Py<PyType>,
}

/// (kind: 0 foreign, 1 the awaited register reply, 2 a state; the state as the feedback type or
/// None; its position unwrapped (rad, NaN if none); the highest temperature it holds or None).
type Receipt<'py> = (u8, Option<Bound<'py, PyAny>>, f64, Option<f64>);

#[pymethods]
impl PyMitReceiver {
    /// The replies of motor `motor_id` (commanded on `cmd_id`, answering on `reply_id`) framed
    /// as `byte0` and `tail` say in `codec`'s ranges; `match_arbitration`: on the arbitration id
    /// alone, else byte 0 too; `service`: register replies share the reply id (Damiao);
    /// `unwrap`: count the position's wraps past ±P_MAX.
    #[new]
    #[allow(clippy::too_many_arguments)]
    fn new(py: Python<'_>, codec: &PyMitCodec, byte0: &str, tail: &str, motor_id: u32, cmd_id: u32,
           reply_id: u32, match_arbitration: bool, service: bool, unwrap: bool) -> PyResult<Self> {
        let rx = mit::Receiver { lim: codec.lim, byte0: self::byte0(byte0)?, tail: self::tail(tail)?,
                                 motor_id, cmd_id, reply_id, match_arbitration, service };
        Ok(PyMitReceiver { rx, unwrap: unwrap.then(|| mit::Unwrap::new(codec.lim.p_max)),
                           feedback_type: codec.feedback_type.clone_ref(py) })
    }

    /// What a standard data frame is to this motor (`reg_pending`: a register reply is awaited).
    fn receive<'py>(&mut self, py: Python<'py>, arbitration_id: u32, data: &Bound<'py, PyAny>,
                    reg_pending: bool) -> PyResult<Receipt<'py>> {
        let d = bytes_of(data)?;
        Ok(match self.rx.receive(arbitration_id, &d, reg_pending) {
            mit::Received::Foreign => (0, None, f64::NAN, None),
            mit::Received::Register => (1, None, f64::NAN, None),
            mit::Received::State(r) => {
                let p = self.unwrap.as_mut().map_or(r.p, |u| u.apply(r.p));
                let temp = match (r.temperature_c, r.temperature2_c) {
                    (Some(a), Some(b)) => Some(a.max(b)),
                    (a, b) => a.or(b),
                };
                let items = (r.motor_id, r.status, r.p, r.v, r.t, r.temperature_c, r.temperature2_c,
                             r.error).into_pyobject(py)?;
                (2, Some(make(self.feedback_type.bind(py), items)?), p, temp)
            }
        })
    }
}

#[pyfunction]
fn mit_f2u(x: f64, lo: f64, hi: f64, bits: u32) -> PyResult<u32> {
    not_nan(&[x])?;
    Ok(mit::f2u(x, lo, hi, bits))
}

#[pyfunction]
fn mit_u2f(u: u32, lo: f64, hi: f64, bits: u32) -> f64 {
    mit::u2f(u, lo, hi, bits)
}

#[pyfunction]
fn mit_lsb(lo: f64, hi: f64, bits: u32) -> f64 {
    mit::lsb(lo, hi, bits)
}

/// A Damiao service frame's 8 data bytes.
#[pyfunction]
fn mit_service<'py>(py: Python<'py>, motor_id: u32, op: u8, rid: u8, value: &Bound<'py, PyAny>)
                    -> PyResult<Bound<'py, PyBytes>> {
    let v = bytes_of(value)?;
    let v: [u8; 4] = v.as_ref().try_into().map_err(|_| PyValueError::new_err(format!(
        "a register value has 4 bytes, got {}", v.len())))?;
    Ok(PyBytes::new(py, &mit::service(motor_id, op, rid, v)))
}

/// (motor id, op, rid, value bytes) of a service frame.
type Service<'py> = (u32, u8, u8, Bound<'py, PyBytes>);

/// A service request's or register reply's fields, else None.
#[pyfunction]
fn mit_parse_service<'py>(py: Python<'py>, data: &Bound<'py, PyAny>) -> PyResult<Option<Service<'py>>> {
    let d = bytes_of(data)?;
    Ok(mit::parse_service(&d).map(|(id, op, rid, v)| (id, op, rid, PyBytes::new(py, &v))))
}

#[pyfunction]
fn mit_register_bytes<'py>(py: Python<'py>, value: f64, is_uint: bool) -> PyResult<Bound<'py, PyBytes>> {
    if is_uint && !(0.0..=u32::MAX as f64).contains(&value.trunc()) {
        return Err(PyOverflowError::new_err(format!("register value {value} is not a u32")));
    }
    Ok(PyBytes::new(py, &mit::register_bytes(value, is_uint)))
}

/// A register's value from its 4 bytes: an int for the integer registers, else a float.
#[pyfunction]
fn mit_register_value<'py>(py: Python<'py>, raw: &Bound<'py, PyAny>, is_uint: bool) -> PyResult<Bound<'py, PyAny>> {
    let r = bytes_of(raw)?;
    let r: [u8; 4] = r.as_ref().try_into().map_err(|_| PyValueError::new_err(format!(
        "a register value has 4 bytes, got {}", r.len())))?;
    let v = mit::register_value(r, is_uint);
    Ok(if is_uint { (v as u32).into_pyobject(py)?.into_any() } else { v.into_pyobject(py)?.into_any() })
}

// -- ODrive ------------------------------------------------------------------------------------

/// A float as float32, refused (as `struct.pack` does) when it is finite and beyond its range.
fn f32_of(x: f64) -> PyResult<f32> {
    let f = x as f32;
    if f.is_infinite() && x.is_finite() {
        return Err(PyOverflowError::new_err(format!("{x} is too large for a float32 field")));
    }
    Ok(f)
}

fn short(what: &str, n: usize) -> PyErr {
    PyValueError::new_err(format!("ODrive {what} must have 8 data bytes, got {n}"))
}

#[pyfunction]
fn odrive_arb_id(node_id: u32, cmd: u32) -> u32 {
    od::arb_id(node_id, cmd)
}

#[pyfunction]
fn odrive_split_id(arbitration_id: u32) -> (u32, u32) {
    od::split_id(arbitration_id)
}

#[pyfunction]
fn odrive_pack_f32x2(py: Python<'_>, a: f64, b: f64) -> PyResult<Bound<'_, PyBytes>> {
    Ok(PyBytes::new(py, &od::pack_f32x2(f32_of(a)?, f32_of(b)?)))
}

/// The two float32 of an 8-byte payload; ValueError naming `what` when it is shorter.
#[pyfunction]
fn odrive_unpack_f32x2(data: &Bound<'_, PyAny>, what: &str) -> PyResult<(f64, f64)> {
    let d = bytes_of(data)?;
    od::unpack_f32x2(&d).map(|(a, b)| (a as f64, b as f64)).ok_or_else(|| short(what, d.len()))
}

#[pyfunction]
fn odrive_pack_u32x2(py: Python<'_>, a: u32, b: u32) -> Bound<'_, PyBytes> {
    PyBytes::new(py, &od::pack_u32x2(a, b))
}

#[pyfunction]
fn odrive_unpack_u32x2(data: &Bound<'_, PyAny>, what: &str) -> PyResult<(u32, u32)> {
    let d = bytes_of(data)?;
    od::unpack_u32x2(&d).ok_or_else(|| short(what, d.len()))
}

#[pyfunction]
fn odrive_pack_u32(py: Python<'_>, a: u32) -> Bound<'_, PyBytes> {
    PyBytes::new(py, &od::pack_u32(a))
}

#[pyfunction]
fn odrive_pack_f32(py: Python<'_>, a: f64) -> PyResult<Bound<'_, PyBytes>> {
    Ok(PyBytes::new(py, &od::pack_f32(f32_of(a)?)))
}

#[pyfunction]
fn odrive_pack_input_pos(py: Python<'_>, pos_turns: f64, vel_ff_turns_s: f64, torque_ff_nm: f64)
                         -> PyResult<Bound<'_, PyBytes>> {
    if vel_ff_turns_s.is_nan() || torque_ff_nm.is_nan() {
        return Err(PyValueError::new_err("cannot pack NaN into Set_Input_Pos"));
    }
    Ok(PyBytes::new(py, &od::pack_input_pos(f32_of(pos_turns)?, vel_ff_turns_s, torque_ff_nm)))
}

/// What a simulated drive reads: the first u32 / float32 / u32 pair, a short payload padded.
#[pyfunction]
fn odrive_padded_u32(data: &Bound<'_, PyAny>) -> PyResult<u32> {
    Ok(od::unpack_u32x2(&od::padded(&bytes_of(data)?)).map_or(0, |v| v.0))
}

#[pyfunction]
fn odrive_padded_f32(data: &Bound<'_, PyAny>) -> PyResult<f64> {
    Ok(od::unpack_f32x2(&od::padded(&bytes_of(data)?)).map_or(0.0, |v| v.0 as f64))
}

#[pyfunction]
fn odrive_padded_u32x2(data: &Bound<'_, PyAny>) -> PyResult<(u32, u32)> {
    Ok(od::unpack_u32x2(&od::padded(&bytes_of(data)?)).unwrap_or((0, 0)))
}

type HeartbeatFields = (u32, u8, u8, bool, bool, bool, bool);

/// A heartbeat's 8 bytes from its fields (axis_error, axis_state, procedure_result,
/// trajectory_done, motor, encoder and controller error flags) in the 0.5 or 0.6 layout.
#[pyfunction]
fn odrive_pack_heartbeat(py: Python<'_>, hb: HeartbeatFields, v05: bool) -> Bound<'_, PyBytes> {
    let hb = od::Heartbeat { axis_error: hb.0, axis_state: hb.1, procedure_result: hb.2,
                             trajectory_done: hb.3, motor_error_flag: hb.4,
                             encoder_error_flag: hb.5, controller_error_flag: hb.6 };
    PyBytes::new(py, &od::pack_heartbeat(&hb, v05))
}

#[pyfunction]
fn odrive_unpack_heartbeat(data: &Bound<'_, PyAny>, v05: bool) -> PyResult<HeartbeatFields> {
    let d = bytes_of(data)?;
    let h = od::unpack_heartbeat(&d, v05).ok_or_else(|| short("heartbeat", d.len()))?;
    Ok((h.axis_error, h.axis_state, h.procedure_result, h.trajectory_done, h.motor_error_flag,
        h.encoder_error_flag, h.controller_error_flag))
}

// -- the wire ----------------------------------------------------------------------------------

fn key_of(key: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<u8>> {
    match key {
        None => Ok(Vec::new()),
        Some(k) if k.is_none() => Ok(Vec::new()),
        Some(k) => Ok(bytes_of(k)?.into_owned()),
    }
}

fn tagger(key: Option<&Bound<'_, PyAny>>) -> PyResult<wire::Tagger> {
    wire::Tagger::new(&key_of(key)?).map_err(PyValueError::new_err)
}

/// The 16-byte tag of `body` under `key` (None or empty: unkeyed, an integrity check only).
#[pyfunction]
#[pyo3(signature = (key, body))]
fn wire_mac<'py>(py: Python<'py>, key: Option<&Bound<'py, PyAny>>, body: &Bound<'py, PyAny>)
                 -> PyResult<Bound<'py, PyBytes>> {
    Ok(PyBytes::new(py, &tagger(key)?.tag(&bytes_of(body)?)))
}

/// Bytes of a message of `joints` joints.
#[pyfunction]
fn wire_size(joints: usize) -> PyResult<usize> {
    wire::check_joints(joints).map_err(PyValueError::new_err)?;
    Ok(wire::size(joints))
}

/// "" if a state (x1, x2, u_f: floats or one value per joint) is physically possible after the
/// previous accepted sample `prev` = (x1, send_ns), else the rejection kind.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (max_speed, max_force, slack_s, x1, x2, u_f, prev, send_ns))]
fn wire_plausible(py: Python<'_>, max_speed: f64, max_force: f64, slack_s: f64, x1: &Bound<'_, PyAny>,
                  x2: &Bound<'_, PyAny>, u_f: &Bound<'_, PyAny>,
                  prev: Option<(Bound<'_, PyAny>, u64)>, send_ns: u64) -> PyResult<&'static str> {
    let lim = wire::Limits { max_speed, max_force, slack_s };
    let x1 = column(py, x1)?;
    let n = x1.len();
    let (x2, u_f) = (column_n(py, x2, n, "x2")?, column_n(py, u_f, n, "u_f")?);
    let px = prev.as_ref().map(|(p, _)| column_n(py, p, n, "previous x1")).transpose()?;
    let spread = |c: Vec<f64>| if c.len() == n { c } else { vec![c[0]; n] };
    let (x2, u_f) = (spread(x2), spread(u_f));
    let px = px.map(spread);
    let prev = px.as_deref().zip(prev.as_ref().map(|p| p.1));
    Ok(wire::plausible(&lim, &x1, &x2, &u_f, prev, send_ns).map_or("", |r| wire::KINDS[r as usize]))
}

/// `encode` for one sender (role code, session id, key): the message's bytes from its fields
/// and a `Packet` of floats, or of arrays over N joints (a float is every joint's value).
/// Immutable (each call builds its own buffer), so any thread may call it.
#[pyclass(frozen, subclass, name = "WireEncoder", module = "common._core")]
pub(crate) struct PyWireEncoder {
    role: u8,
    session: u32,
    tagger: wire::Tagger,
}

impl PyWireEncoder {
    /// The message of a header's fields and a packet's values (its 6 fields' columns of n
    /// joints, one after the other): what `encode` writes.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn encode_values(&self, seq: u64, send_ns: u64, echo_seq: u64, echo_send_ns: u64,
                                hold_ns: u64, flags: u32, epoch: u64, echo_epoch: u64, values: &[f64])
                                -> PyResult<Vec<u8>> {
        let h = wire::Header { role: self.role, session: self.session, flags, epoch, seq, send_ns,
                               echo_epoch, echo_seq, echo_send_ns, hold_ns };
        let mut buf = Vec::new();
        wire::encode_into(&mut buf, &h, values, &self.tagger).map_err(PyValueError::new_err)?;
        Ok(buf)
    }
}

#[pymethods]
impl PyWireEncoder {
    #[new]
    #[pyo3(signature = (role, session, key=None))]
    fn new(role: u8, session: u32, key: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        Ok(PyWireEncoder { role, session, tagger: tagger(key)? })
    }

    #[allow(clippy::too_many_arguments)]
    fn encode<'py>(&self, py: Python<'py>, seq: u64, send_ns: u64, echo_seq: u64,
                   echo_send_ns: u64, hold_ns: u64, packet: &Bound<'py, PyAny>, flags: u32,
                   epoch: u64, echo_epoch: u64) -> PyResult<Bound<'py, PyBytes>> {
        let p = packet.downcast::<PyTuple>()?;
        if p.len() != 6 {
            return Err(PyValueError::new_err(format!("a packet has 6 fields, got {}", p.len())));
        }
        let mut values = Vec::with_capacity(6);
        let x1 = p.get_item(0)?;
        let arm = x1.downcast::<PyFloat>().is_err()
            && x1.is_instance(&numpy(py)?.getattr("ndarray")?)?;
        if arm {
            let first = column(py, &x1)?;
            let n = first.len();
            wire::check_joints(n).map_err(PyValueError::new_err)?;
            values.resize(6 * n, 0.0);
            values[..n].copy_from_slice(&first);
            for f in 1..6 {
                let c = column_n(py, &p.get_item(f)?, n, "packet field")?;
                let row = &mut values[f * n..(f + 1) * n];
                if c.len() == n { row.copy_from_slice(&c) } else { row.fill(c[0]) }
            }
        } else {
            for f in 0..6 {
                let v = p.get_item(f)?;
                values.push(match v.downcast::<PyFloat>() {
                    Ok(x) => x.value(),
                    Err(_) => v.extract::<f64>()?,
                });
            }
        }
        let buf = self.encode_values(seq, send_ns, echo_seq, echo_send_ns, hold_ns, flags, epoch,
                                     echo_epoch, &values)?;
        Ok(PyBytes::new(py, &buf))
    }
}

/// The checks and decoding of one remote role's messages (`wire::Decoder`), returning each
/// accepted one as `message_type` (role name, session, seq, send_ns, echo_seq, echo_send_ns,
/// hold_ns, packet, flags, epoch, echo_epoch) with a `packet_type` of floats for one joint,
/// of arrays for N. Never raises on bad bytes: None, counted in `rejections`.
#[pyclass(subclass, name = "WireDecoder", module = "common._core")]
struct PyWireDecoder {
    d: wire::Decoder,
    role_name: Py<PyString>,
    packet_type: Py<PyType>,
    message_type: Py<PyType>,
}

#[pymethods]
impl PyWireDecoder {
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (session, role, role_name, key, limits, joints, hello_flag, packet_type,
                        message_type))]
    fn new(session: u32, role: u8, role_name: Py<PyString>, key: Option<&Bound<'_, PyAny>>,
           limits: (f64, f64, f64), joints: usize, hello_flag: u32, packet_type: Py<PyType>,
           message_type: Py<PyType>) -> PyResult<Self> {
        let lim = wire::Limits { max_speed: limits.0, max_force: limits.1, slack_s: limits.2 };
        let d = wire::Decoder::new(session, role, &key_of(key)?, lim, joints, hello_flag)
            .map_err(PyValueError::new_err)?;
        Ok(PyWireDecoder { d, role_name, packet_type, message_type })
    }

    /// The message in `data`, or None (counted in `rejections`) if it is not acceptable.
    fn decode<'py>(&mut self, py: Python<'py>, data: &Bound<'py, PyAny>) -> PyResult<Option<Bound<'py, PyAny>>> {
        let raw: Cow<[u8]> = if let Ok(b) = data.downcast::<PyBytes>() {
            Cow::Borrowed(b.as_bytes())
        } else {
            // what `bytes(data)` makes of it; anything it cannot convert is not a message
            match py.get_type::<PyBytes>().call1((data,)) {
                Ok(b) => Cow::Owned(b.downcast::<PyBytes>()?.as_bytes().to_vec()),
                Err(_) => {
                    self.d.reject(wire::Reject::Size);
                    return Ok(None);
                }
            }
        };
        let Some(h) = self.d.decode(&raw) else { return Ok(None) };
        let n = self.d.joints;
        let pt = self.packet_type.bind(py);
        let packet = if n == 1 {
            make(pt, PyTuple::new(py, (0..6).map(|i| wire::value(&raw, i)))?)?
        } else {
            let v: Vec<f64> = (0..6 * n).map(|i| wire::value(&raw, i)).collect();
            let a = array(py, 6, n, &v)?;
            make(pt, PyTuple::new(py, (0..6).map(|r| a.get_item(r)).collect::<PyResult<Vec<_>>>()?)?)?
        };
        let items = (self.role_name.clone_ref(py), h.session, h.seq, h.send_ns, h.echo_seq,
                     h.echo_send_ns, h.hold_ns, packet, h.flags, h.epoch, h.echo_epoch).into_pyobject(py)?;
        make(self.message_type.bind(py), items).map(Some)
    }

    #[getter]
    fn session_id(&self) -> u32 {
        self.d.session
    }

    #[getter]
    fn joints(&self) -> usize {
        self.d.joints
    }

    /// The joint count of a peer's rejected messages (a diagnosis; 0: none seen).
    #[getter]
    fn peer_joints(&self) -> usize {
        self.d.peer_joints
    }

    /// The peer's epoch followed (0: none yet).
    #[getter]
    fn peer_epoch(&self) -> u64 {
        self.d.peer_epoch
    }

    #[getter]
    fn newest_seq(&self) -> u64 {
        self.d.newest_seq
    }

    /// Newer epochs after the first.
    #[getter]
    fn restarts(&self) -> u64 {
        self.d.restarts
    }

    /// Messages accepted (since the last reset: a link's statistics set it to 0).
    #[getter]
    fn get_accepted(&self) -> u64 {
        self.d.accepted
    }

    #[setter]
    fn set_accepted(&mut self, n: u64) {
        self.d.accepted = n;
    }

    /// Every rejection so far, of any kind (never reset).
    #[getter]
    fn rejected(&self) -> u64 {
        self.d.rejected
    }

    /// Rejections by kind (a new dict each time); set from a dict to reset the counts.
    #[getter]
    fn get_rejections<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        for (k, n) in wire::KINDS.iter().zip(self.d.rejections) {
            out.set_item(k, n)?;
        }
        Ok(out)
    }

    #[setter]
    fn set_rejections(&mut self, counts: &Bound<'_, PyDict>) -> PyResult<()> {
        for (i, k) in wire::KINDS.iter().enumerate() {
            self.d.rejections[i] = match counts.get_item(k)? {
                Some(v) => v.extract()?,
                None => 0,
            };
        }
        Ok(())
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("MIT_BITS", (mit::P_BITS, mit::V_BITS, mit::K_BITS, mit::T_BITS))?;
    m.add("MIT_DM_OPS", (mit::OP_REFRESH, mit::OP_READ, mit::OP_WRITE, mit::OP_SAVE))?;
    m.add_class::<PyMitCodec>()?;
    m.add_class::<PyMitReceiver>()?;
    m.add_function(wrap_pyfunction!(mit_f2u, m)?)?;
    m.add_function(wrap_pyfunction!(mit_u2f, m)?)?;
    m.add_function(wrap_pyfunction!(mit_lsb, m)?)?;
    m.add_function(wrap_pyfunction!(mit_service, m)?)?;
    m.add_function(wrap_pyfunction!(mit_parse_service, m)?)?;
    m.add_function(wrap_pyfunction!(mit_register_bytes, m)?)?;
    m.add_function(wrap_pyfunction!(mit_register_value, m)?)?;
    m.add("ODRIVE_DLC", od::DLC)?;
    m.add_function(wrap_pyfunction!(odrive_arb_id, m)?)?;
    m.add_function(wrap_pyfunction!(odrive_split_id, m)?)?;
    m.add_function(wrap_pyfunction!(odrive_pack_f32x2, m)?)?;
    m.add_function(wrap_pyfunction!(odrive_unpack_f32x2, m)?)?;
    m.add_function(wrap_pyfunction!(odrive_pack_u32x2, m)?)?;
    m.add_function(wrap_pyfunction!(odrive_unpack_u32x2, m)?)?;
    m.add_function(wrap_pyfunction!(odrive_pack_u32, m)?)?;
    m.add_function(wrap_pyfunction!(odrive_pack_f32, m)?)?;
    m.add_function(wrap_pyfunction!(odrive_pack_input_pos, m)?)?;
    m.add_function(wrap_pyfunction!(odrive_padded_u32, m)?)?;
    m.add_function(wrap_pyfunction!(odrive_padded_f32, m)?)?;
    m.add_function(wrap_pyfunction!(odrive_padded_u32x2, m)?)?;
    m.add_function(wrap_pyfunction!(odrive_pack_heartbeat, m)?)?;
    m.add_function(wrap_pyfunction!(odrive_unpack_heartbeat, m)?)?;
    m.add("WIRE_MAGIC", wire::MAGIC)?;
    m.add("WIRE_VERSION", wire::VERSION)?;
    m.add("WIRE_HEAD", wire::HEAD)?;
    m.add("WIRE_MAC_SIZE", wire::MAC_SIZE)?;
    m.add("WIRE_MAX_JOINTS", wire::MAX_JOINTS)?;
    m.add("WIRE_V1_SIZE", wire::V1_SIZE)?;
    m.add("WIRE_KEY_MAX_BYTES", wire::KEY_MAX_BYTES)?;
    m.add("WIRE_PERSON", PyBytes::new(m.py(), wire::PERSON))?;
    m.add("WIRE_REJECTION_KINDS", PyTuple::new(m.py(), wire::KINDS)?)?;
    m.add_function(wrap_pyfunction!(wire_mac, m)?)?;
    m.add_function(wrap_pyfunction!(wire_size, m)?)?;
    m.add_function(wrap_pyfunction!(wire_plausible, m)?)?;
    m.add_class::<PyWireEncoder>()?;
    m.add_class::<PyWireDecoder>()?;
    crate::bindings_drive::register(m)?;
    Ok(())
}
