//! The MIT mini-cheetah CAN frames (docs/spec/CAN.md §1): floats to the command's and the
//! reply's unsigned fields and back, the torque field's rounding, and Damiao's 0x7FF service
//! frames. Bytes in, bytes out; which vendor frames which way is the Python protocol package's
//! (`common/motors/protocols/mit/codec.py`: the profiles, ids and names).
//!
//! Floats map to unsigned ints with Katz's clamp-then-truncate formula (§1.2), so a decoded value
//! is below the encoded one by less than one LSB. Each formula is written in the order the
//! reference codecs compute it, so the bytes are those of the spec's worked examples (§1.9).

pub const P_BITS: u32 = 16;
pub const V_BITS: u32 = 12;
pub const K_BITS: u32 = 12;
pub const T_BITS: u32 = 12;

/// The first seven bytes of a special frame (§1.5); the eighth tells enable, disable, zero and
/// clear apart.
pub const SPECIAL_PREFIX: [u8; 7] = [0xFF; 7];

/// Damiao's service operations on 0x7FF (§1.8.2).
pub const OP_REFRESH: u8 = 0xCC;
pub const OP_READ: u8 = 0x33;
pub const OP_WRITE: u8 = 0x55;
pub const OP_SAVE: u8 = 0xAA;

/// Ranges the firmware maps the fields onto (rad, rad/s, N·m; kp, kd from 0).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    pub p_max: f64,
    pub v_max: f64,
    pub t_max: f64,
    pub kp_max: f64,
    pub kd_max: f64,
}

/// What byte 0 of a reply holds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Byte0 {
    Id,       // the motor id
    StatusId, // Damiao: status << 4 | id & 0xF
}

/// What bytes 6 and 7 of an 8-byte reply hold.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tail {
    None,
    TempErr, // CubeMars: motor temperature, error code
    Temps,   // Damiao: MOSFET and rotor temperatures
}

/// How a torque goes into its 12-bit field (`torque_to_send`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rounding {
    Truncate,
    Nearest,
    Dither,
}

impl Rounding {
    pub fn from_name(name: &str) -> Option<Rounding> {
        match name {
            "truncate" => Some(Rounding::Truncate),
            "nearest" => Some(Rounding::Nearest),
            "dither" => Some(Rounding::Dither),
            _ => None,
        }
    }
}

fn top(bits: u32) -> f64 {
    ((1u32 << bits) - 1) as f64
}

/// Clamp, then truncate (Katz `float_to_uint` with the clamp CubeMars' pack_cmd adds). A NaN
/// packs as `lo` (the bindings refuse one before it gets here).
pub fn f2u(x: f64, lo: f64, hi: f64, bits: u32) -> u32 {
    let x = if x < lo { lo } else if x > hi { hi } else if x.is_nan() { lo } else { x };
    ((x - lo) * top(bits) / (hi - lo)) as u32
}

pub fn u2f(u: u32, lo: f64, hi: f64, bits: u32) -> f64 {
    u as f64 * (hi - lo) / top(bits) + lo
}

/// The value of one step of a field.
pub fn lsb(lo: f64, hi: f64, bits: u32) -> f64 {
    (hi - lo) / top(bits)
}

/// A command's setpoints: p, v, kp, kd, t.
pub type Command = [f64; 5];

fn command_bytes(pi: u32, vi: u32, kpi: u32, kdi: u32, ti: u32) -> [u8; 8] {
    [(pi >> 8) as u8, pi as u8, (vi >> 4) as u8, (((vi & 0xF) << 4) | (kpi >> 8)) as u8, kpi as u8,
     (kdi >> 4) as u8, (((kdi & 0xF) << 4) | (ti >> 8)) as u8, ti as u8]
}

/// The 8 data bytes of a command (classic order P16 V12 KP12 KD12 T12).
pub fn pack_command(lim: &Limits, c: &Command) -> [u8; 8] {
    let pi = f2u(c[0], -lim.p_max, lim.p_max, P_BITS);
    let vi = f2u(c[1], -lim.v_max, lim.v_max, V_BITS);
    let kpi = f2u(c[2], 0.0, lim.kp_max, K_BITS);
    let kdi = f2u(c[3], 0.0, lim.kd_max, K_BITS);
    let ti = f2u(c[4], -lim.t_max, lim.t_max, T_BITS);
    let d = command_bytes(pi, vi, kpi, kdi, ti);
    if d[..7] == SPECIAL_PREFIX {
        // p, v, kp and kd all at their maxima would read as a special frame: one kd LSB less
        return command_bytes(pi, vi, kpi, kdi - 1, ti);
    }
    d
}

/// A command's bytes back to values (what the simulated drive does).
pub fn unpack_command(lim: &Limits, d: &[u8; 8]) -> Command {
    let (d0, d1, d2, d3, d4, d5, d6, d7) =
        (d[0] as u32, d[1] as u32, d[2] as u32, d[3] as u32, d[4] as u32, d[5] as u32,
         d[6] as u32, d[7] as u32);
    let pi = (d0 << 8) | d1;
    let vi = (d2 << 4) | (d3 >> 4);
    let kpi = ((d3 & 0xF) << 8) | d4;
    let kdi = (d5 << 4) | (d6 >> 4);
    let ti = ((d6 & 0xF) << 8) | d7;
    [u2f(pi, -lim.p_max, lim.p_max, P_BITS), u2f(vi, -lim.v_max, lim.v_max, V_BITS),
     u2f(kpi, 0.0, lim.kp_max, K_BITS), u2f(kdi, 0.0, lim.kd_max, K_BITS),
     u2f(ti, -lim.t_max, lim.t_max, T_BITS)]
}

/// (torque to put in the frame, new residual) for `rounding`, so that the drive's decoded
/// torque is the command as nearly as the 12-bit field allows: `Truncate` sends it as it is
/// (decodes up to 1 LSB low), `Nearest` adds half an LSB, `Dither` also carries each frame's
/// quantisation error into the next (no mean bias; a ±1 LSB alternation at the frame rate).
pub fn torque_to_send(lim: &Limits, t_nm: f64, rounding: Rounding, residual: f64) -> (f64, f64) {
    let (lo, hi) = (-lim.t_max, lim.t_max);
    let step = lsb(lo, hi, T_BITS);
    if rounding == Rounding::Truncate {
        return (t_nm, 0.0);
    }
    let target = t_nm + if rounding == Rounding::Dither { residual } else { 0.0 };
    let send = target + 0.5 * step;
    if rounding != Rounding::Dither {
        return (send, 0.0);
    }
    let got = u2f(f2u(send, lo, hi, T_BITS), lo, hi, T_BITS);
    // at a torque limit the error cannot be paid back: keep the residual within an LSB
    (send, (target - got).min(step).max(-step))
}

/// The frame's torque for `t_nm` (kp = kd = 0, p = v = 0) and the new residual: what a
/// torque-controlled joint sends each tick.
pub fn torque_command(lim: &Limits, t_nm: f64, rounding: Rounding, residual: f64) -> ([u8; 8], f64) {
    let (send, r) = torque_to_send(lim, t_nm, rounding, residual);
    (pack_command(lim, &[0.0, 0.0, 0.0, 0.0, send]), r)
}

/// A temperature as its byte: rounded half to even, within 0..=255.
fn u8_of(x: f64) -> u8 {
    x.round_ties_even().clamp(0.0, 255.0) as u8
}

/// One reply's values (what the drive measured and says).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reply {
    pub motor_id: u8,
    pub status: Option<u8>,   // Damiao's status nibble
    pub p: f64,
    pub v: f64,
    pub t: f64,
    pub temperature_c: Option<f64>,
    pub temperature2_c: Option<f64>,
    pub error: Option<u8>,
}

/// A reply's bytes (what the simulated drive sends), its first `dlc` (at most 8) of them.
#[allow(clippy::too_many_arguments)]
pub fn pack_reply(lim: &Limits, byte0: Byte0, tail: Tail, motor_id: u32, p: f64, v: f64, t: f64,
                  status: u32, temperature_c: f64, temperature2_c: f64, error: u32, dlc: usize)
                  -> ([u8; 8], usize) {
    let pi = f2u(p, -lim.p_max, lim.p_max, P_BITS);
    let vi = f2u(v, -lim.v_max, lim.v_max, V_BITS);
    let ti = f2u(t, -lim.t_max, lim.t_max, T_BITS);
    let b0 = match byte0 {
        Byte0::StatusId => (((status & 0xF) << 4) | (motor_id & 0xF)) as u8,
        Byte0::Id => motor_id as u8,
    };
    let (b6, b7) = match tail {
        Tail::TempErr => (u8_of(temperature_c), error as u8),
        Tail::Temps => (u8_of(temperature_c), u8_of(temperature2_c)),
        Tail::None => (0, 0),
    };
    ([b0, (pi >> 8) as u8, pi as u8, (vi >> 4) as u8, (((vi & 0xF) << 4) | (ti >> 8)) as u8,
      ti as u8, b6, b7], dlc.min(8))
}

/// Decode a 6- or 8-byte reply; Err(length) for any other length.
pub fn unpack_reply(lim: &Limits, byte0: Byte0, tail: Tail, d: &[u8]) -> Result<Reply, usize> {
    if d.len() != 6 && d.len() != 8 {
        return Err(d.len());
    }
    let pi = ((d[1] as u32) << 8) | d[2] as u32;
    let vi = ((d[3] as u32) << 4) | (d[4] as u32 >> 4);
    let ti = ((d[4] as u32 & 0xF) << 8) | d[5] as u32;
    let (motor_id, status) = match byte0 {
        Byte0::StatusId => (d[0] & 0xF, Some(d[0] >> 4)),
        Byte0::Id => (d[0], None),
    };
    let (mut temperature_c, mut temperature2_c, mut error) = (None, None, None);
    if d.len() == 8 {
        match tail {
            Tail::TempErr => {
                temperature_c = Some(d[6] as f64);
                error = Some(d[7]);
            }
            Tail::Temps => {
                temperature_c = Some(d[6] as f64);
                temperature2_c = Some(d[7] as f64);
            }
            Tail::None => {}
        }
    }
    Ok(Reply { motor_id, status, p: u2f(pi, -lim.p_max, lim.p_max, P_BITS),
               v: u2f(vi, -lim.v_max, lim.v_max, V_BITS), t: u2f(ti, -lim.t_max, lim.t_max, T_BITS),
               temperature_c, temperature2_c, error })
}

/// A Damiao service frame's data: the motor id (little-endian u16), the operation, the
/// register id and its 4 value bytes.
pub fn service(motor_id: u32, op: u8, rid: u8, value: [u8; 4]) -> [u8; 8] {
    [motor_id as u8, (motor_id >> 8) as u8, op, rid, value[0], value[1], value[2], value[3]]
}

/// (motor id, op, rid, value bytes) of a service request or a register reply, else None.
pub fn parse_service(d: &[u8]) -> Option<(u32, u8, u8, [u8; 4])> {
    if d.len() != 8 || ![OP_REFRESH, OP_READ, OP_WRITE, OP_SAVE].contains(&d[2]) {
        return None;
    }
    Some((d[0] as u32 | (d[1] as u32) << 8, d[2], d[3], [d[4], d[5], d[6], d[7]]))
}

/// A register value as the drive holds it: a u32 for the integer registers, else a float32
/// (little-endian both).
pub fn register_bytes(value: f64, is_uint: bool) -> [u8; 4] {
    if is_uint { (value as u32).to_le_bytes() } else { (value as f32).to_le_bytes() }
}

pub fn register_value(raw: [u8; 4], is_uint: bool) -> f64 {
    if is_uint { u32::from_le_bytes(raw) as f64 } else { f32::from_le_bytes(raw) as f64 }
}

/// Counts the wraps of a position confined to ±half (a reply's ±P_MAX): the position beyond.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Unwrap {
    pub half: f64,
    pub turns: i64,
    pub last: Option<f64>,
}

impl Unwrap {
    pub fn new(half: f64) -> Unwrap {
        Unwrap { half, turns: 0, last: None }
    }

    pub fn apply(&mut self, p: f64) -> f64 {
        if let Some(last) = self.last {
            let d = p - last;
            if d > self.half {
                self.turns -= 1;
            } else if d < -self.half {
                self.turns += 1;
            }
        }
        self.last = Some(p);
        p + self.turns as f64 * 2.0 * self.half
    }
}

/// What one received frame is to a motor's driver (`Receiver::receive`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Received {
    Foreign,             // not this motor's reply (our own command echoed, another drive's, ...)
    Register,            // the register reply the driver waits for (Damiao 0x7FF service)
    State(Reply),        // a state reply
}

/// One motor's side of the bus (§1.6): which frames are its replies, decoded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Receiver {
    pub lim: Limits,
    pub byte0: Byte0,
    pub tail: Tail,
    pub motor_id: u32,
    pub cmd_id: u32,
    pub reply_id: u32,
    pub match_arbitration: bool, // Damiao: match on the arbitration id alone (ids > 15)
    pub service: bool,           // Damiao: register replies come on the reply id too
}

impl Receiver {
    /// A standard data frame's meaning: `reg_pending`, a register read or write waits for its
    /// reply. A Damiao register reply nobody waits for (a `teleop can regs` read answered late)
    /// is foreign, not a state (its byte 0 would read as status 0, disabled).
    pub fn receive(&self, arbitration_id: u32, d: &[u8], reg_pending: bool) -> Received {
        let ours = |svc: Option<(u32, u8, u8, [u8; 4])>| svc.filter(|s| s.0 == self.motor_id);
        if reg_pending && arbitration_id == self.reply_id {
            if let Some((_, op, _, _)) = ours(parse_service(d)) {
                if op == OP_READ || op == OP_WRITE {
                    return Received::Register;
                }
            }
        }
        // our own command (udp_multicast echoes it), or no reply's length
        if arbitration_id == self.cmd_id || (d.len() != 6 && d.len() != 8) || arbitration_id != self.reply_id {
            return Received::Foreign;
        }
        if !self.match_arbitration && d[0] as u32 != (self.motor_id & 0xFF) {
            return Received::Foreign;
        }
        if self.service && ours(parse_service(d)).is_some() {
            return Received::Foreign;
        }
        match unpack_reply(&self.lim, self.byte0, self.tail, d) {
            Ok(r) => Received::State(r),
            Err(_) => Received::Foreign,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // CAN.md §1.7 / §1.9
    const AK80_6: Limits = Limits { p_max: 12.5, v_max: 76.0, t_max: 12.0, kp_max: 500.0, kd_max: 5.0 };
    const DM_J4310: Limits = Limits { p_max: 12.5, v_max: 30.0, t_max: 10.0, kp_max: 500.0, kd_max: 5.0 };

    fn h(s: &str) -> Vec<u8> {
        s.split_whitespace().map(|b| u8::from_str_radix(b, 16).unwrap()).collect()
    }

    #[test]
    fn the_specs_worked_commands() {
        assert_eq!(pack_command(&AK80_6, &[1.0, 0.5, 20.0, 1.0, 0.8]).to_vec(), h("8A 3C 80 C0 A3 33 38 88"));
        assert_eq!(pack_command(&AK80_6, &[0.0, 0.0, 0.0, 0.0, 1.5]).to_vec(), h("7F FF 7F F0 00 00 08 FF"));
        assert_eq!(pack_command(&AK80_6, &[0.0; 5]).to_vec(), h("7F FF 7F F0 00 00 07 FF"));
        assert_eq!(pack_command(&DM_J4310, &[0.0, 0.0, 0.0, 0.5, 1.0]).to_vec(), h("7F FF 7F F0 00 19 98 CC"));
        assert_eq!(pack_command(&DM_J4310, &[0.5, 0.0, 10.0, 0.3, 0.0]).to_vec(), h("85 1E 7F F0 51 0F 57 FF"));
    }

    #[test]
    fn the_specs_worked_replies() {
        let r = unpack_reply(&AK80_6, Byte0::Id, Tail::TempErr, &h("01 8A 3C 80 C8 88 23 00")).unwrap();
        assert_eq!((r.motor_id, r.status, r.temperature_c, r.error), (1, None, Some(35.0), Some(0)));
        assert!((r.p - 0.99966).abs() < 1e-5 && (r.v - 0.46398).abs() < 1e-5 && (r.t - 0.8).abs() < 1e-4);
        let (d, n) = pack_reply(&AK80_6, Byte0::Id, Tail::TempErr, 1, 1.0, 0.5, 0.8, 0, 35.0, 0.0, 0, 8);
        assert_eq!(d[..n].to_vec(), h("01 8A 3C 80 C8 88 23 00"));
        let r = unpack_reply(&DM_J4310, Byte0::StatusId, Tail::Temps, &h("11 85 1E 7B B8 32 20 1E")).unwrap();
        assert_eq!((r.status, r.motor_id, r.temperature_c, r.temperature2_c), (Some(1), 1, Some(32.0), Some(30.0)));
        assert!((r.p - 0.49992).abs() < 1e-5 && (r.v + 1.0037).abs() < 1e-4 && (r.t - 0.2466).abs() < 1e-4);
        assert_eq!(unpack_reply(&AK80_6, Byte0::Id, Tail::None, &[0; 7]), Err(7));
        let six = unpack_reply(&AK80_6, Byte0::Id, Tail::TempErr, &h("03 8A 3C 80 C8 88")).unwrap();
        assert_eq!((six.motor_id, six.temperature_c, six.error), (3, None, None));
    }

    #[test]
    fn the_specs_service_frames() {
        assert_eq!(service(1, OP_REFRESH, 0, [0; 4]).to_vec(), h("01 00 CC 00 00 00 00 00"));
        assert_eq!(service(1, OP_READ, 0x15, [0; 4]).to_vec(), h("01 00 33 15 00 00 00 00"));
        assert_eq!(service(1, OP_WRITE, 0x0A, register_bytes(1.0, true)).to_vec(), h("01 00 55 0A 01 00 00 00"));
        assert_eq!(service(1, OP_WRITE, 0x09, register_bytes(400.0, true)).to_vec(), h("01 00 55 09 90 01 00 00"));
        let (id, op, rid, raw) = parse_service(&h("01 00 33 15 00 00 48 41")).unwrap();
        assert_eq!((id, op, rid, register_value(raw, false)), (1, OP_READ, 0x15, 12.5));
        assert_eq!(parse_service(&h("01 00 12 15 00 00 48 41")), None);
        assert_eq!(parse_service(&h("01 00 33 15 00 00 48")), None);
    }

    #[test]
    fn a_receiver_takes_its_replies_only() {
        let rx = Receiver { lim: DM_J4310, byte0: Byte0::StatusId, tail: Tail::Temps, motor_id: 1,
                            cmd_id: 0x01, reply_id: 0x11, match_arbitration: true, service: true };
        let state = h("11 85 1E 7B B8 32 20 1E");
        assert!(matches!(rx.receive(0x11, &state, false), Received::State(r) if r.status == Some(1)));
        assert_eq!(rx.receive(0x01, &state, false), Received::Foreign);     // our command echoed
        assert_eq!(rx.receive(0x12, &state, false), Received::Foreign);     // another drive's
        assert_eq!(rx.receive(0x11, &state[..7], false), Received::Foreign);
        let reg = h("01 00 33 15 00 00 48 41");
        assert_eq!(rx.receive(0x11, &reg, true), Received::Register);
        assert_eq!(rx.receive(0x11, &reg, false), Received::Foreign);       // late: not a state
        let ak = Receiver { lim: AK80_6, byte0: Byte0::Id, tail: Tail::TempErr, motor_id: 3, cmd_id: 3,
                            reply_id: 0, match_arbitration: false, service: false };
        assert!(matches!(ak.receive(0, &h("03 8A 3C 80 C8 88 23 00"), false), Received::State(_)));
        assert_eq!(ak.receive(0, &h("04 8A 3C 80 C8 88 23 00"), false), Received::Foreign);
    }

    #[test]
    fn unwrap_counts_the_turns() {
        let mut u = Unwrap::new(12.5);
        assert_eq!(u.apply(12.0), 12.0);
        assert_eq!(u.apply(-12.0), 13.0);        // wrapped past +12.5
        assert_eq!(u.apply(12.0), 12.0);         // and back
        assert_eq!(u.apply(12.4), 12.4);
    }

    #[test]
    fn a_command_at_all_maxima_is_no_special_frame() {
        let l = AK80_6;
        let d = pack_command(&l, &[l.p_max, l.v_max, l.kp_max, l.kd_max, l.t_max]);
        assert_eq!(d[..5], [0xFF; 5]);
        assert_ne!(d[..7], SPECIAL_PREFIX);
    }

    #[test]
    fn out_of_range_is_clamped_and_nan_is_the_low_end() {
        assert_eq!(f2u(1e9, -12.0, 12.0, 12), f2u(12.0, -12.0, 12.0, 12));
        assert_eq!(f2u(-1e9, -12.0, 12.0, 12), 0);
        assert_eq!(f2u(f64::NAN, -12.0, 12.0, 12), 0);
    }

    /// A small generator, so the round trips need no crate.
    struct Lcg(u64);
    impl Lcg {
        fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            lo + (hi - lo) * ((self.0 >> 11) as f64 / (1u64 << 53) as f64)
        }
    }

    fn within_one_lsb_below(x: f64, got: f64, lo: f64, hi: f64, bits: u32) {
        let step = lsb(lo, hi, bits);
        assert!(got <= x + 1e-9 * step && x - got < step * (1.0 + 1e-9), "{x} -> {got}");
    }

    #[test]
    fn ten_thousand_round_trips_decode_within_one_lsb_below() {
        let mut g = Lcg(20261225);
        let l = DM_J4310;
        for _ in 0..10_000 {
            let c = [g.uniform(-l.p_max, l.p_max), g.uniform(-l.v_max, l.v_max),
                     g.uniform(0.0, l.kp_max), g.uniform(0.0, l.kd_max), g.uniform(-l.t_max, l.t_max)];
            let b = unpack_command(&l, &pack_command(&l, &c));
            within_one_lsb_below(c[0], b[0], -l.p_max, l.p_max, P_BITS);
            within_one_lsb_below(c[1], b[1], -l.v_max, l.v_max, V_BITS);
            within_one_lsb_below(c[2], b[2], 0.0, l.kp_max, K_BITS);
            within_one_lsb_below(c[3], b[3], 0.0, l.kd_max, K_BITS);
            within_one_lsb_below(c[4], b[4], -l.t_max, l.t_max, T_BITS);
            let (d, n) = pack_reply(&l, Byte0::StatusId, Tail::Temps, 5, c[0], c[1], c[4], 1, 40.0, 38.0, 0, 8);
            let r = unpack_reply(&l, Byte0::StatusId, Tail::Temps, &d[..n]).unwrap();
            assert_eq!((r.motor_id, r.status), (5, Some(1)));
            within_one_lsb_below(c[0], r.p, -l.p_max, l.p_max, P_BITS);
            within_one_lsb_below(c[4], r.t, -l.t_max, l.t_max, T_BITS);
        }
    }

    #[test]
    fn dither_averages_to_the_command_and_stays_within_an_lsb() {
        let l = DM_J4310;
        let one = lsb(-l.t_max, l.t_max, T_BITS);
        for t in [0.0, 1.234, -7.77] {
            let (mut r, mut total) = (0.0, 0.0);
            for _ in 0..400 {
                let (d, nr) = torque_command(&l, t, Rounding::Dither, r);
                r = nr;
                let got = unpack_command(&l, &d)[4];
                assert!((got - t).abs() <= one + 1e-9);
                total += got;
            }
            assert!((total / 400.0 - t).abs() < 0.02 * one, "{t}");
            let near = unpack_command(&l, &torque_command(&l, t, Rounding::Nearest, 0.0).0)[4];
            assert!((near - t).abs() <= 0.5 * one + 1e-9);
        }
    }
}
