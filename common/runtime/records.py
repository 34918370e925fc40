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


_JSON_TYPES = {float: "number", int: "integer", str: "string"}
TICK_FIELDS: dict[str, str] = {k: _JSON_TYPES[t] for k, t in get_type_hints(TickRecord).items()}

# What an arm's record holds one value of per joint (an array, joint i at index i); the rest
# (timing, link, supervisor) is one value for the whole side.
JOINT_FIELDS: tuple[str, ...] = (
    "x1", "x2", "x_true", "v_true", "f_ext_true", "x_h", "u", "u_raw", "u_f", "t_hat", "u_c",
    "sigma", "phi_hat", "psi_hat", "chi", "remote_x1", "remote_x2", "remote_uf", "remote_a0",
    "remote_a1", "remote_a2", "energy_in", "energy_out", "dissipated")
JOINT_INDEX: tuple[int, ...] = tuple(TickRecord._fields.index(k) for k in JOINT_FIELDS)


def tick_fields(joints: int = 1) -> dict[str, object]:
    """The tick channel's field types: `TICK_FIELDS`, an arm's per-joint fields as arrays of
    numbers (a JSON Schema Foxglove plots element by element, e.g. ``.x1[2]``)."""
    if joints == 1:
        return dict(TICK_FIELDS)
    arr = {"type": "array", "items": {"type": "number"}, "minItems": joints, "maxItems": joints}
    return {k: (arr if k in JOINT_FIELDS else t) for k, t in TICK_FIELDS.items()}


class EventKind(str, Enum):
    """What an event record says happened; `.value` is what the log holds."""
    START = "start"
    WARNING = "warning"
    ERROR = "error"
    REALTIME = "realtime"
    STOP = "stop"
    DISABLED = "disabled"
    HOLD = "hold"           # the stop's hold before the disable (runtime.stop_hold_s)
    # phase changes are logged under the new phase's name (`common.control.side.PHASES`)
