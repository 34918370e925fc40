"""The typed records a side's loop writes: one `TickRecord` per tick, and the events.

The channel schemas are derived from these definitions (`TICK_FIELDS`), so the log and the
loop cannot disagree on a field.
"""

from __future__ import annotations

from enum import Enum
from typing import NamedTuple, get_type_hints


class TickRecord(NamedTuple):
    """One tick of one side: what the loop used and produced, enough to replay the step.
    Positions in degrees, velocities in deg/s, forces and commands in the paper's force units,
    times in seconds unless a name says otherwise; NaN where a value does not exist (no remote
    sample yet, no true state on hardware)."""
    t_s: float               # experiment time; −1 before the coupling first ramps in
    seq: int                 # tick number of this record
    missed: int              # loop deadlines missed before this tick
    tx_seq: int              # sequence number of the message sent
    x1: float                # measured position
    x2: float                # measured velocity
    x_true: float            # true plant state (simulated plants only)
    v_true: float
    f_ext_true: float        # true external force (simulated plants only)
    x_h: float               # operator target (simulated master)
    u: float                 # applied (saturated) command
    u_raw: float             # command before saturation
    u_f: float               # the force value sent (15)
    t_hat: float
    u_c: float
    sigma: float
    phi_hat: float
    psi_hat: float
    chi: float
    remote_x1: float         # the remote sample used
    remote_x2: float
    remote_uf: float
    remote_a0: float         # the delay mode's values (`ModeSpec.aux_names`)
    remote_a1: float
    remote_a2: float
    remote_seq: int          # its sequence number; −1 for none
    remote_age_s: float
    newest_seq: int          # newest remote message delivered so far
    playout_late: int        # ticks the playout buffer held an older sample
    playout_behind: int      # ticks the sample used is behind the newest
    gain: float              # coupling gain
    phase: int               # supervisor phase (`common.control.side.Phase`)
    energy_in: float         # the delay mode's diagnostics (`DIAG_NAMES`)
    energy_out: float
    dissipated: float
    compute_us: float        # from the wake-up to the record
    lateness_us: float       # wake-up after the deadline
    deadline_ns: int         # this tick's deadline on CLOCK_MONOTONIC (the pacer's); the
                             # record's log time is the same instant in wall-clock ns


_JSON_TYPES = {float: "number", int: "integer", str: "string"}
TICK_FIELDS: dict[str, str] = {k: _JSON_TYPES[t] for k, t in get_type_hints(TickRecord).items()}

# What an arm's record holds one value of per joint (an array, joint i at index i); the rest
# (timing, link, supervisor) is one value for the whole side.
JOINT_FIELDS: tuple[str, ...] = (
    "x1", "x2", "x_true", "v_true", "f_ext_true", "x_h", "u", "u_raw", "u_f", "t_hat", "u_c",
    "sigma", "phi_hat", "psi_hat", "chi", "remote_x1", "remote_x2", "remote_uf", "remote_a0",
    "remote_a1", "remote_a2", "energy_in", "energy_out", "dissipated")
JOINT_INDEX: tuple[int, ...] = tuple(TickRecord._fields.index(k) for k in JOINT_FIELDS)


F = "force units (the paper's; times can.torque_nm_per_unit on a motor: N·m)"
# Each tick field's unit, as its schema's description says it (tests check every field has one).
TICK_UNITS: dict[str, str] = {
    "t_s": "s", "seq": "tick", "missed": "deadlines", "tx_seq": "message sequence number",
    "x1": "deg", "x2": "deg/s", "x_true": "deg", "v_true": "deg/s", "f_ext_true": F, "x_h": "deg",
    "u": F, "u_raw": F, "u_f": F, "t_hat": F, "u_c": F,
    "sigma": "deg/s (σ = λe + ė of (11))", "phi_hat": F + " (φ̂ of (14); ASMO: its gain L̂)",
    "psi_hat": "force units/s (ψ̂ as it enters (8))",
    "chi": "deg/s (χ = x2 − ϕ of (6); ASMO: x2 − v̂)",
    "remote_x1": "deg", "remote_x2": "deg/s", "remote_uf": F,
    "remote_a0": "the delay mode's own (run metadata: aux_names)", "remote_a1": "as remote_a0",
    "remote_a2": "as remote_a0", "remote_seq": "message sequence number (−1: none)",
    "remote_age_s": "s", "newest_seq": "message sequence number", "playout_late": "ticks",
    "playout_behind": "ticks", "gain": "1 (0 uncoupled, 1 coupled)",
    "phase": "common.control.side.Phase", "energy_in": "force units · deg",
    "energy_out": "force units · deg", "dissipated": "force units · deg", "compute_us": "µs",
    "lateness_us": "µs", "deadline_ns": "ns, CLOCK_MONOTONIC of the side's host"}


def tick_fields(joints: int = 1) -> dict[str, object]:
    """The tick channel's field schemas: `TICK_FIELDS`' types with each field's unit
    (`TICK_UNITS`) as its description; an arm's per-joint fields are arrays of numbers (a JSON
    Schema Foxglove plots element by element, e.g. ``.x1[2]``)."""
    out: dict[str, object] = {}
    for k, t in TICK_FIELDS.items():
        if joints > 1 and k in JOINT_FIELDS:
            out[k] = {"type": "array", "items": {"type": "number"}, "minItems": joints,
                      "maxItems": joints, "description": f"per joint, {TICK_UNITS[k]}"}
        else:
            out[k] = {"type": t, "description": TICK_UNITS[k]}
    return out


class EventKind(str, Enum):
    """What an event record says happened; `.value` is what the log holds."""
    WAITING = "waiting"     # for the peer, before its authentication (the endpoints)
    REGISTERS = "registers checked"   # the motor side's check before the wait (`report`)
    START = "start"
    WARNING = "warning"
    ERROR = "error"
    REALTIME = "realtime"
    STOP = "stop"
    DISABLED = "disabled"
    HOLD = "hold"           # the stop's hold before the disable (runtime.stop_hold_s)
    # phase changes are logged under the new phase's name (`common.control.side.PHASES`)
