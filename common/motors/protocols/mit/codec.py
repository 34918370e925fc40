"""The MIT mini-cheetah CAN protocol as one pure codec with vendor/model profiles.

Spec: `shared/spec/CAN.md` §1. Command: 8 bytes, p16 v12 kp12 kd12 t12 packed big-endian (§1.3);
reply: byte 0 id (or Damiao ``status<<4 | id``), p16 v12 t12, then two vendor bytes (§1.4).
Floats map to unsigned ints with Katz's clamp-then-truncate formula (§1.2), so a decoded value is
below the encoded one by less than one LSB, and 0 is not exactly representable.

Vendor differences carried by `MitProfile`: default ranges, reply arbitration id, what byte 0 of
the reply holds, what bytes 6 and 7 hold, and the reply length. Everything here is pure: a typed
command becomes a `Frame`, a frame's bytes become a typed `MitFeedback`. The packing of the fields
is the control core's (`common/core/src/can_mit.rs`: each `MitLimits` holds its `codec`); this
module says which profile frames which way and names the frames, registers and codes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

from common import _core
from common.motors.frame import Frame

P_BITS, V_BITS, K_BITS, T_BITS = _core.MIT_BITS

# Special frames (§1.5), built once.
ENABLE = bytes([0xFF] * 7 + [0xFC])
DISABLE = bytes([0xFF] * 7 + [0xFD])
ZERO_POSITION = bytes([0xFF] * 7 + [0xFE])
CLEAR_ERROR = bytes([0xFF] * 7 + [0xFB])        # Damiao only
SPECIAL = {ENABLE: "enable", DISABLE: "disable", ZERO_POSITION: "zero", CLEAR_ERROR: "clear"}

# Damiao service frames on 0x7FF (§1.8.2)
DM_SERVICE_ID = 0x7FF
DM_OP_REFRESH, DM_OP_READ, DM_OP_WRITE, DM_OP_SAVE = _core.MIT_DM_OPS  # 0xCC 0x33 0x55 0xAA
DM_RID_MST_ID, DM_RID_ESC_ID, DM_RID_TIMEOUT, DM_RID_CTRL_MODE = 7, 8, 9, 10
DM_RID_PMAX, DM_RID_VMAX, DM_RID_TMAX = 21, 22, 23
DM_UINT_RIDS = frozenset(list(range(7, 11)) + list(range(13, 17)) + [35, 36])
DM_MODE_MIT = 1

# Damiao status nibble (byte 0 high nibble), §1.8.2
DM_STATUS = {
    0x0: "disabled", 0x1: "enabled", 0x8: "over-voltage", 0x9: "under-voltage",
    0xA: "over-current", 0xB: "MOSFET over-temperature", 0xC: "coil over-temperature",
    0xD: "communication lost (drive timeout)", 0xE: "overload",
}
DM_DISABLED, DM_ENABLED, DM_TIMEOUT = 0x0, 0x1, 0xD
DM_OVER_TEMPERATURE = (0xB, 0xC)

# CubeMars error byte (byte 7), §1.8.1
CUBEMARS_ERRORS = {
    0: "none", 1: "over-temperature", 2: "over-current", 3: "over-voltage", 4: "under-voltage",
    5: "encoder fault", 6: "phase-current unbalance",
}
CUBEMARS_OVER_TEMPERATURE = 1

# Vendors whose drives speak CAN FD (Damiao: "supports CAN FD, up to 5 Mbit/s" in its motor
# manuals; OpenArm runs its Damiao arms at 1 Mbit/s nominal, 5 Mbit/s data).
FD_VENDORS = frozenset({"damiao"})


class MitCommand(NamedTuple):
    """Setpoints of the drive's law τ = kp(p − p_des)… in rad, rad/s, N·m/rad, N·m·s/rad, N·m."""
    p: float = 0.0
    v: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    t: float = 0.0


class MitFeedback(NamedTuple):
    """One decoded reply."""
    motor_id: int            # byte 0 (Damiao: its low nibble)
    status: int | None       # Damiao status nibble, else None
    p: float                 # rad, within ±p_max (wraps)
    v: float                 # rad/s
    t: float                 # N·m (the drive's estimate from i_q)
    temperature_c: float | None       # CubeMars motor temp, Damiao MOSFET temp
    temperature2_c: float | None      # Damiao rotor temp
    error: int | None        # CubeMars error code


@dataclass(frozen=True)
class MitLimits:
    """Ranges the drive's firmware maps the integer fields onto (rad, rad/s, N·m), and `codec`,
    the crate's packing over them (`_core.MitCodec`)."""
    p_max: float
    v_max: float
    t_max: float
    kp_max: float = 500.0
    kd_max: float = 5.0

    def __post_init__(self) -> None:
        # built once per set of ranges; not a field, so equality and `replace` see the ranges
        object.__setattr__(self, "codec", _core.MitCodec(
            self.p_max, self.v_max, self.t_max, self.kp_max, self.kd_max, MitCommand, MitFeedback))


@dataclass(frozen=True)
class MitProfile:
    """A model on a vendor's firmware: ranges plus the vendor's framing."""
    name: str
    vendor: str                  # "damiao", "cubemars", "katz", "myactuator"
    limits: MitLimits
    cmd_id_base: int = 0         # command arbitration id = cmd_id_base + motor_id
    reply_id_offset: int | None = None  # reply id = motor_id + offset (None: reply_id_fixed)
    reply_id_fixed: int = 0      # reply arbitration id when no per-motor offset
    byte0: str = "id"            # "id": byte 0 = motor id; "status_id": Damiao status<<4 | id&0xF
    tail: str = "none"           # bytes 6/7: "temp_err" (CubeMars), "temps" (Damiao), "none"
    reply_dlc: int = 8
    match_arbitration: bool = True   # Damiao: match replies on arbitration id (ids > 15)

    def cmd_id(self, motor_id: int) -> int:
        return self.cmd_id_base + motor_id

    def reply_id(self, motor_id: int) -> int:
        if self.reply_id_offset is not None:
            return motor_id + self.reply_id_offset
        return self.reply_id_fixed

    def with_limits(self, **overrides: float) -> "MitProfile":
        """A copy with some ranges replaced (0 or None keeps the profile's value)."""
        kw = {k: v for k, v in overrides.items() if v}
        return replace(self, limits=replace(self.limits, **kw)) if kw else self


def _dm(name: str, p: float, v: float, t: float) -> MitProfile:
    return MitProfile(name, "damiao", MitLimits(p, v, t), reply_id_offset=0x10,
                      byte0="status_id", tail="temps")


def _ak(name: str, v: float, t: float, p: float = 12.5) -> MitProfile:
    # CubeMars V1.x/V2 MIT firmware: drivers match data[0] == motor id; reply id is the host's
    # (Katz CAN_MASTER, default 0) — §1.6.
    return MitProfile(name, "cubemars", MitLimits(p, v, t), reply_id_fixed=0x000, byte0="id",
                      tail="temp_err", match_arbitration=False)


# Ranges: CAN.md §1.7 (CubeMars manual V1.0.8 p.50; Damiao per openarm_can / LeRobot).
PROFILES: dict[str, MitProfile] = {p.name: p for p in (
    _dm("dm-j4310", 12.5, 30.0, 10.0),
    _dm("dm-j4310-48v", 12.5, 50.0, 10.0),
    _dm("dm-j4340", 12.5, 10.0, 28.0),
    _dm("dm-j6006", 12.5, 45.0, 20.0),
    _dm("dm-j8006", 12.5, 45.0, 40.0),
    _dm("dm-j8009", 12.5, 45.0, 54.0),
    _ak("ak10-9", 50.0, 65.0),
    _ak("ak60-6", 45.0, 15.0),
    _ak("ak70-10", 50.0, 25.0),
    _ak("ak80-6", 76.0, 12.0),
    _ak("ak80-9", 50.0, 18.0),
    MitProfile("katz", "katz", MitLimits(12.5, 65.0, 18.0), reply_id_fixed=0x000, byte0="id",
               tail="none", reply_dlc=6, match_arbitration=False),
    MitProfile("myactuator", "myactuator", MitLimits(12.5, 45.0, 10.0), cmd_id_base=0x400,
               reply_id_offset=0x500, byte0="id", tail="none"),
)}


f2u = _core.mit_f2u      # (x, lo, hi, bits): clamp, then truncate (Katz `float_to_uint`)
u2f = _core.mit_u2f      # (u, lo, hi, bits): the field's value
lsb = _core.mit_lsb      # (lo, hi, bits): the value of one step of a field


def pack_command(lim: MitLimits, cmd: MitCommand) -> bytes:
    """The 8 data bytes of a command (classic order P16 V12 KP12 KD12 T12); p, v, kp and kd all
    at their maxima would read as a special frame, so kd is one LSB less there."""
    return lim.codec.pack_command(*cmd)


def unpack_command(lim: MitLimits, d: bytes) -> MitCommand:
    """A command's bytes back to values (what the simulated drive does)."""
    return lim.codec.unpack_command(d)


def command_frame(prof: MitProfile, motor_id: int, cmd: MitCommand) -> Frame:
    return Frame(prof.cmd_id(motor_id), pack_command(prof.limits, cmd))


def torque_frame(prof: MitProfile, motor_id: int, t_nm: float) -> Frame:
    """Pure torque mode: kp = kd = 0, p = v = 0."""
    return Frame(prof.cmd_id(motor_id), pack_command(prof.limits, MitCommand(t=t_nm)))


def torque_command(prof: MitProfile, motor_id: int, t_nm: float, rounding: str,
                   residual: float = 0.0) -> tuple[Frame, float]:
    """(the pure torque frame for `t_nm`, the new residual) under `rounding`, as
    `torque_to_send` then `torque_frame` give them: a torque joint's tick, one call."""
    data, residual = prof.limits.codec.torque_command(t_nm, rounding, residual)
    return Frame(prof.cmd_id(motor_id), data), residual


def torque_to_send(lim: MitLimits, t_nm: float, rounding: str, residual: float = 0.0
                   ) -> tuple[float, float]:
    """(torque to put in the frame, new residual) for `rounding` (`keys.TORQUE_ROUNDING`),
    so that the drive's decoded torque is the command as nearly as the 12-bit field allows
    (§1.2: `float_to_uint` truncates, so a plain command decodes up to 1 LSB low, 0.5 LSB on
    average, and 0 N·m as −0.5 LSB).

    - ``truncate``: the command as it is (the reference codecs' behaviour);
    - ``nearest``: half an LSB added, so truncation rounds to the nearest level (error ±0.5 LSB);
    - ``dither``: first-order error feedback: the quantisation error of each frame is added to
      the next, so the decoded torque averages to the command over a few frames (no bias at
      any torque, 0 N·m included; the price is a ±1 LSB alternation at the frame rate).
    """
    return lim.codec.torque_to_send(t_nm, rounding, residual)


def special_frame(prof: MitProfile, motor_id: int, data: bytes) -> Frame:
    return Frame(prof.cmd_id(motor_id), data)


def special_kind(data: bytes) -> str | None:
    """'enable', 'disable', 'zero', 'clear' for a special frame, else None."""
    return SPECIAL.get(bytes(data)) if len(data) == 8 else None


def pack_reply(prof: MitProfile, motor_id: int, p: float, v: float, t: float, *,
               status: int = DM_ENABLED, temperature_c: float = 0.0,
               temperature2_c: float = 0.0, error: int = 0, dlc: int | None = None) -> bytes:
    """A reply's bytes (what the simulated drive sends)."""
    return prof.limits.codec.pack_reply(
        prof.byte0, prof.tail, motor_id, p, v, t, status, temperature_c, temperature2_c, error,
        prof.reply_dlc if dlc is None else dlc)


def unpack_reply(prof: MitProfile, d: bytes) -> MitFeedback:
    """Decode a 6- or 8-byte reply; raises ValueError on any other length."""
    return prof.limits.codec.unpack_reply(d, prof.byte0, prof.tail)


def reply_matches(prof: MitProfile, motor_id: int, reply_id: int, arbitration_id: int,
                  data: bytes) -> bool:
    """Whether a received frame is this motor's reply (§1.6 robust rule)."""
    if arbitration_id == prof.cmd_id(motor_id) or len(data) not in (6, 8):
        return False                           # our own command (udp_multicast echoes it)
    if arbitration_id != reply_id:
        return False
    if prof.match_arbitration:
        return True
    return data[0] == (motor_id & 0xFF)


RX_FOREIGN, RX_REGISTER, RX_STATE = 0, 1, 2       # what `receiver(...).receive` says a frame is


def receiver(prof: MitProfile, motor_id: int, reply_id: int, unwrap: bool) -> "_core.MitReceiver":
    """One motor's receive side: `.receive(arbitration_id, data, reg_pending)` is (kind, the
    `MitFeedback` of a state, its position unwrapped past ±P_MAX when `unwrap`, the highest
    temperature it holds or None) for a standard data frame, by `reply_matches`' rule, a
    Damiao register reply nobody waits for not taken for a state (its byte 0 would read as
    status 0, disabled)."""
    return _core.MitReceiver(prof.limits.codec, prof.byte0, prof.tail, motor_id,
                             prof.cmd_id(motor_id), reply_id, prof.match_arbitration,
                             prof.vendor == "damiao", unwrap)


# -- Damiao service frames (0x7FF) -----------------------------------------------------------

def dm_service(motor_id: int, op: int, rid: int = 0, value: bytes = bytes(4)) -> Frame:
    return Frame(DM_SERVICE_ID, _core.mit_service(motor_id, op, rid, value))


def dm_refresh(motor_id: int) -> Frame:
    """Ask for a state reply without commanding anything (harmless: used by `can scan`)."""
    return dm_service(motor_id, DM_OP_REFRESH)


def dm_save(motor_id: int) -> Frame:
    """Store every register to flash (Damiao does it only while disabled; no reply)."""
    return dm_service(motor_id, DM_OP_SAVE, 0x01)


def dm_read_register(motor_id: int, rid: int) -> Frame:
    return dm_service(motor_id, DM_OP_READ, rid)


def dm_register_value(rid: int, value: float | int) -> bytes:
    """A register's 4 value bytes: a little-endian u32 for the integer registers, else float32."""
    return _core.mit_register_bytes(value, rid in DM_UINT_RIDS)


def dm_decode_register_value(rid: int, raw: bytes) -> float | int:
    return _core.mit_register_value(raw, rid in DM_UINT_RIDS)


def dm_write_register(motor_id: int, rid: int, value: float | int) -> Frame:
    return dm_service(motor_id, DM_OP_WRITE, rid, dm_register_value(rid, value))


def dm_parse_service(data: bytes) -> tuple[int, int, int, bytes] | None:
    """(motor_id, op, rid, value bytes) of a 0x7FF request or a register reply, else None."""
    return _core.mit_parse_service(data)


def describe_fault(prof: MitProfile, fb: MitFeedback, enabled: bool) -> str:
    """Why a reply says the drive is in fault, or '' (pure: the driver adds the motor's name)."""
    if prof.byte0 == "status_id" and fb.status is not None:
        if fb.status not in (DM_DISABLED, DM_ENABLED):
            name = DM_STATUS.get(fb.status, "unknown")
            return f"drive status 0x{fb.status:X} ({name})"
        if enabled and fb.status == DM_DISABLED:
            return ("drive reports disabled (status 0x0) while enabled: disabled from elsewhere "
                    "(`teleop can disable`, another host) or reset")
    if fb.error:
        name = CUBEMARS_ERRORS.get(fb.error, "unknown")
        return f"drive error code {fb.error} ({name})"
    return ""
