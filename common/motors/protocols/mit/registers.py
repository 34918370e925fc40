"""Damiao drive registers over 0x7FF (CAN.md §1.8.2): read them, compare them with teleop's
config, and (only when asked) write them.

The drive's PMAX/VMAX/TMAX are the ranges its firmware maps the MIT integer fields onto; when
they differ from the ranges teleop packs with (`can.p_max_rad` etc., or the profile's), every
position, velocity and torque is scaled wrong by their ratio and nothing on the bus shows it. So
`teleop can check` reads them before it enables anything and fails on a mismatch, and
`teleop can regs --write` writes teleop's values (to RAM: a power cycle restores the flash
values; store them with the vendor's tool once they are right).
"""

from __future__ import annotations

from typing import NamedTuple

from common.config import CanConfig
from common.motors.protocols.mit import codec as mit

# name -> (RID, unit, what it is)
DM_REGISTERS: dict[str, tuple[int, str, str]] = {
    "MST_ID": (mit.DM_RID_MST_ID, "", "arbitration id of the drive's replies (can.reply_id)"),
    "ESC_ID": (mit.DM_RID_ESC_ID, "", "the drive's command id (can.motor_id)"),
    "TIMEOUT": (mit.DM_RID_TIMEOUT, "50 µs", "the drive's own watchdog (0: off; "
                "can.drive_timeout_ms)"),
    "CTRL_MODE": (mit.DM_RID_CTRL_MODE, "", "control mode: 1 MIT (what teleop speaks), "
                  "2 POS_VEL, 3 VEL, 4 POS_FORCE"),
    "PMAX": (mit.DM_RID_PMAX, "rad", "position range ±PMAX (can.p_max_rad or the profile's)"),
    "VMAX": (mit.DM_RID_VMAX, "rad/s", "velocity range ±VMAX (can.v_max_rad_s or the profile's)"),
    "TMAX": (mit.DM_RID_TMAX, "N·m", "torque range ±TMAX (can.t_max_nm or the profile's)"),
}
WRITABLE = ("MST_ID", "TIMEOUT", "CTRL_MODE", "PMAX", "VMAX", "TMAX")   # by `can regs --write`
ID_WRITABLE = ("MST_ID", "ESC_ID")                      # by `can set-id`, one drive at a time
RANGE_REL_TOL = 1e-4


class RegisterReply(NamedTuple):
    value: float | int
    arbitration_id: int          # where the reply came: the drive's MST_ID in fact


def wanted(c: CanConfig) -> dict[str, float | int | None]:
    """What teleop's config needs in each register (None: teleop does not care)."""
    from common.motors.protocols.mit.keys import mit_profile, mit_reply_id
    prof = mit_profile(c)
    lim = prof.limits
    return {"MST_ID": mit_reply_id(c, prof), "ESC_ID": c.motor_id,
            "TIMEOUT": round(c.drive_timeout_ms * 20) if c.drive_timeout_ms > 0 else None,
            "CTRL_MODE": mit.DM_MODE_MIT, "PMAX": lim.p_max, "VMAX": lim.v_max, "TMAX": lim.t_max}


def same(name: str, have: float | int, want: float | int) -> bool:
    if name in ("PMAX", "VMAX", "TMAX"):
        return abs(have - want) <= RANGE_REL_TOL * max(abs(want), 1e-9)
    return int(have) == int(want)


def mismatches(have: dict[str, float | int | None], c: CanConfig,
               names: tuple[str, ...] = ("MST_ID", "CTRL_MODE", "PMAX", "VMAX", "TMAX")
               ) -> list[str]:
    """One line per register whose drive value differs from what the config needs."""
    want = wanted(c)
    out = []
    for name in names:
        w, h = want.get(name), have.get(name)
        if w is None or h is None or same(name, h, w):
            continue
        rid, unit, _ = DM_REGISTERS[name]
        out.append(f"drive register {name} (RID {rid}) is {fmt(name, h)}{' ' + unit if unit else ''}"
                   f", teleop's config needs {fmt(name, w)}: {hint(name)}")
    return out


def hint(name: str) -> str:
    if name in ("PMAX", "VMAX", "TMAX"):
        key = {"PMAX": "can.p_max_rad", "VMAX": "can.v_max_rad_s", "TMAX": "can.t_max_nm"}[name]
        return (f"every value would be scaled wrong; set {key} to the drive's value, or write "
                f"teleop's with `teleop can regs --write`")
    if name == "MST_ID":
        return "set can.reply_id to the drive's, or write teleop's with `teleop can regs --write`"
    if name == "CTRL_MODE":
        return "the drive ignores MIT frames in another mode; `teleop can regs --write` sets MIT"
    return "`teleop can regs --write` writes teleop's value"


def fmt(name: str, v: float | int) -> str:
    if name in ("MST_ID", "ESC_ID"):
        return f"0x{int(v):X}"
    if name in ("PMAX", "VMAX", "TMAX"):
        return f"{float(v):g}"
    return str(int(v))


def _exchange(bus, motor_id: int, frame, op: int, rid: int, timeout_s: float
              ) -> RegisterReply | None:
    """Send one 0x7FF frame and wait for the drive's register reply, on any arbitration id
    (a wrong MST_ID is what a read must be able to find), or None at timeout."""
    from common.motors.driver import frames_within, send_request
    send_request(bus, frame)
    for m in frames_within(bus, timeout_s):
        if m.is_extended_id or m.arbitration_id == mit.DM_SERVICE_ID:
            continue                              # our own request, echoed (udp_multicast)
        svc = mit.dm_parse_service(bytes(m.data))
        if svc is not None and svc[0] == motor_id and svc[1] == op and svc[2] == rid:
            return RegisterReply(mit.dm_decode_register_value(rid, svc[3]), m.arbitration_id)
    return None


def read(bus, motor_id: int, name: str, timeout_s: float) -> RegisterReply | None:
    rid = DM_REGISTERS[name][0]
    return _exchange(bus, motor_id, mit.dm_read_register(motor_id, rid), mit.DM_OP_READ, rid,
                     timeout_s)


def read_all(bus, motor_id: int, timeout_s: float) -> dict[str, RegisterReply | None]:
    return {name: read(bus, motor_id, name, timeout_s) for name in DM_REGISTERS}


def write(bus, motor_id: int, name: str, value: float | int, timeout_s: float
          ) -> RegisterReply | None:
    """Write one register (RAM); the drive's echo, or None."""
    if name not in WRITABLE + ID_WRITABLE:
        raise ValueError(f"register {name} is not writable here (writable: "
                         f"{', '.join(WRITABLE + ID_WRITABLE[1:])})")
    rid = DM_REGISTERS[name][0]
    return _exchange(bus, motor_id, mit.dm_write_register(motor_id, rid, value), mit.DM_OP_WRITE,
                     rid, timeout_s)


def check_config(cfg) -> tuple[dict[str, float | int | None], list[str], str]:
    """Read the drive's registers on a bus of its own and compare them with `cfg`:
    (values, one line per problem, a warning or ''). Nothing is enabled or written."""
    from common.motors.driver import bus_faults, open_bus
    c = cfg.can
    bus = open_bus(c)
    try:
        with bus_faults(c, "a register read over 0x7FF"):
            got = read_all(bus, c.motor_id, c.enable_timeout_s / 5)
    finally:
        bus.shutdown()
    have = {k: (r.value if r is not None else None) for k, r in got.items()}
    if all(v is None for v in have.values()):
        return have, [f"no answer to a register read on 0x7FF from motor 0x{c.motor_id:02X} "
                      f"(check power, ids and bitrate; a firmware without a register service: "
                      f"can.registers_readable = false)"], ""
    warning = ""
    if have.get("TIMEOUT") == 0 and c.drive_timeout_ms <= 0:
        warning = ("the drive's own watchdog (TIMEOUT) is off and can.drive_timeout_ms is 0: a "
                   "killed host leaves its last torque on")
    return have, mismatches(have, c), warning
