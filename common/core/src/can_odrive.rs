//! ODrive CANSimple payloads (docs/spec/CAN.md §2): arbitration ids `node << 5 | cmd`, and the
//! 8-byte little-endian layouts of the messages torque control uses (float32 pairs, u32 pairs,
//! Set_Input_Pos, the 0.6 and 0.5 heartbeats). Which message is which command id is the Python
//! protocol package's (`common/motors/protocols/odrive/codec.py`).

pub const DLC: usize = 8;

pub fn arb_id(node_id: u32, cmd: u32) -> u32 {
    ((node_id & 0x3F) << 5) | (cmd & 0x1F)
}

/// (node id, command id) of an arbitration id.
pub fn split_id(arbitration_id: u32) -> (u32, u32) {
    ((arbitration_id >> 5) & 0x3F, arbitration_id & 0x1F)
}

fn join(a: [u8; 4], b: [u8; 4]) -> [u8; 8] {
    [a[0], a[1], a[2], a[3], b[0], b[1], b[2], b[3]]
}

fn word(d: &[u8], at: usize) -> [u8; 4] {
    [d[at], d[at + 1], d[at + 2], d[at + 3]]
}

/// Two float32 (Encoder_Estimates, Temperature, Torques, Iq, Set_Limits).
pub fn pack_f32x2(a: f32, b: f32) -> [u8; 8] {
    join(a.to_le_bytes(), b.to_le_bytes())
}

/// The two float32 of an 8-byte payload; None when it is shorter.
pub fn unpack_f32x2(d: &[u8]) -> Option<(f32, f32)> {
    (d.len() >= DLC).then(|| (f32::from_le_bytes(word(d, 0)), f32::from_le_bytes(word(d, 4))))
}

/// Two u32 (Set_Controller_Mode, Get_Error).
pub fn pack_u32x2(a: u32, b: u32) -> [u8; 8] {
    join(a.to_le_bytes(), b.to_le_bytes())
}

pub fn unpack_u32x2(d: &[u8]) -> Option<(u32, u32)> {
    (d.len() >= DLC).then(|| (u32::from_le_bytes(word(d, 0)), u32::from_le_bytes(word(d, 4))))
}

/// A payload's first 8 bytes, a short one padded with zeros (what a simulated drive reads).
pub fn padded(d: &[u8]) -> [u8; 8] {
    let mut out = [0u8; 8];
    let n = d.len().min(8);
    out[..n].copy_from_slice(&d[..n]);
    out
}

/// One u32 then 4 pad bytes (Set_Axis_State: the DBC's length is 8).
pub fn pack_u32(a: u32) -> [u8; 8] {
    join(a.to_le_bytes(), [0; 4])
}

/// One float32 then 4 pad bytes (Set_Input_Torque).
pub fn pack_f32(a: f32) -> [u8; 8] {
    join(a.to_le_bytes(), [0; 4])
}

fn milli_i16(x: f64) -> i16 {
    (x * 1000.0).round_ties_even().clamp(-32768.0, 32767.0) as i16
}

/// Set_Input_Pos: position float32 (turns), velocity and torque feed-forward as i16 × 0.001.
pub fn pack_input_pos(pos_turns: f32, vel_ff_turns_s: f64, torque_ff_nm: f64) -> [u8; 8] {
    let (v, t) = (milli_i16(vel_ff_turns_s).to_le_bytes(), milli_i16(torque_ff_nm).to_le_bytes());
    join(pos_turns.to_le_bytes(), [v[0], v[1], t[0], t[1]])
}

/// A heartbeat's fields (`flags`: motor, encoder, controller error flags, 0.5 only).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Heartbeat {
    pub axis_error: u32,
    pub axis_state: u8,
    pub procedure_result: u8, // 0.6 only (0 on 0.5)
    pub trajectory_done: bool,
    pub motor_error_flag: bool,
    pub encoder_error_flag: bool,
    pub controller_error_flag: bool,
}

/// 0.6: error u32, state u8, procedure result u8, trajectory done (bit 0 of byte 6).
/// 0.5.6: error u32, state u8, then flags in bit 0 of bytes 5, 6, 7 and bit 7 of byte 7.
pub fn pack_heartbeat(hb: &Heartbeat, v05: bool) -> [u8; 8] {
    let e = hb.axis_error.to_le_bytes();
    let tail = if v05 {
        [hb.motor_error_flag as u8, hb.encoder_error_flag as u8,
         (if hb.trajectory_done { 0x80 } else { 0 }) | hb.controller_error_flag as u8]
    } else {
        [hb.procedure_result, hb.trajectory_done as u8, 0]
    };
    [e[0], e[1], e[2], e[3], hb.axis_state, tail[0], tail[1], tail[2]]
}

pub fn unpack_heartbeat(d: &[u8], v05: bool) -> Option<Heartbeat> {
    if d.len() < DLC {
        return None;
    }
    let (axis_error, axis_state) = (u32::from_le_bytes(word(d, 0)), d[4]);
    Some(if v05 {
        Heartbeat { axis_error, axis_state, procedure_result: 0, trajectory_done: d[7] & 0x80 != 0,
                    motor_error_flag: d[5] & 1 != 0, encoder_error_flag: d[6] & 1 != 0,
                    controller_error_flag: d[7] & 1 != 0 }
    } else {
        Heartbeat { axis_error, axis_state, procedure_result: d[5], trajectory_done: d[6] & 1 != 0,
                    motor_error_flag: false, encoder_error_flag: false, controller_error_flag: false }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(s: &str) -> Vec<u8> {
        s.split_whitespace().map(|b| u8::from_str_radix(b, 16).unwrap()).collect()
    }

    // CAN.md §2.7, node 3: Set_Controller_Mode 0x0B, Set_Axis_State 0x07, Set_Input_Torque 0x0E,
    // Set_Input_Pos 0x0C, Get_Encoder_Estimates 0x09, Heartbeat 0x01
    #[test]
    fn the_specs_worked_examples() {
        assert_eq!(arb_id(3, 0x0B), 0x06B);
        assert_eq!(pack_u32x2(1, 1).to_vec(), h("01 00 00 00 01 00 00 00"));
        assert_eq!(arb_id(3, 0x07), 0x067);
        assert_eq!(pack_u32(8).to_vec(), h("08 00 00 00 00 00 00 00"));
        assert_eq!(arb_id(3, 0x0E), 0x06E);
        assert_eq!(pack_f32(0.5).to_vec(), h("00 00 00 3F 00 00 00 00"));
        assert_eq!(pack_input_pos(1.25, 0.5, -0.2).to_vec(), h("00 00 A0 3F F4 01 38 FF"));
        assert_eq!(unpack_f32x2(&h("00 00 20 40 00 00 80 BF")), Some((2.5, -1.0)));
        assert_eq!(pack_f32x2(2.5, -1.0).to_vec(), h("00 00 20 40 00 00 80 BF"));
        let hb = unpack_heartbeat(&h("00 00 00 00 08 00 00 00"), false).unwrap();
        assert_eq!((hb.axis_error, hb.axis_state), (0, 8));
        assert_eq!(split_id(0x06E), (3, 0x0E));
        assert_eq!(arb_id(1, 0x0C), 0x2C);
    }

    #[test]
    fn the_heartbeat_layouts_differ_and_each_round_trips() {
        let raw = h("00 00 00 00 01 00 01 00");           // 0.6 idle, trajectory done
        let six = unpack_heartbeat(&raw, false).unwrap();
        assert!(six.trajectory_done && !six.encoder_error_flag);
        let five = unpack_heartbeat(&raw, true).unwrap();  // bit 48 reads as the encoder flag
        assert!(five.encoder_error_flag && !five.trajectory_done);
        for v05 in [false, true] {
            let hb = Heartbeat { axis_error: 0x0100_0000, axis_state: 1, procedure_result: 0,
                                 trajectory_done: true, motor_error_flag: v05,
                                 encoder_error_flag: false, controller_error_flag: v05 };
            assert_eq!(unpack_heartbeat(&pack_heartbeat(&hb, v05), v05), Some(hb));
        }
        assert_eq!(unpack_heartbeat(&[0; 7], false), None);
    }

    #[test]
    fn short_payloads_are_refused_or_padded() {
        assert_eq!(unpack_f32x2(&[0; 4]), None);
        assert_eq!(unpack_u32x2(&[0; 7]), None);
        assert_eq!(padded(&[8]), [8, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(milli_i16(1e6), 32767);
        assert_eq!(milli_i16(-1e6), -32768);
        assert_eq!((milli_i16(0.0025), milli_i16(0.0035)), (2, 4));   // half to even, as Python's round
    }
}
