"""The safe stop's hold: before a side disables its actuator it holds the joint where the stop
found it, so a gravity-loaded joint does not drop while the drive is still powered.

``hold_command(p, x1, x2) -> u``: a spring toward the held position and a damper, saturated;
the same law as the slave's safe mode, for both roles (the master's safe mode only damps, which
lets a loaded joint sink). ``hold_drop`` is how far the joint has left the held position, for the
shell's report against `runtime.stop_max_drop_deg`. Pure; the command is the crate's (the slave's
safe behaviour, `common/core/src/slave.rs`, saturated).
"""

from __future__ import annotations

from typing import Any, NamedTuple

from common import _core
from common.config import Config


class HoldParams(NamedTuple):
    hold_x: float              # deg: where the joint is held
    stiffness: float           # force per deg
    damping: float             # force per deg/s
    u_max: float
    ticks: int                 # how long the hold lasts
    max_drop_deg: float


def hold_params(cfg: Config, hold_x: float, dt: float | None = None) -> HoldParams:
    r = cfg.runtime
    dt = r.period_s if dt is None else dt
    return HoldParams(hold_x, r.hold_stiffness, r.safe_damping, cfg.bilateral.u_max,
                      int(round(r.stop_hold_s / dt)), r.stop_max_drop_deg)


def hold_command(p: HoldParams, x1: Any, x2: Any) -> Any:
    return _core.hold_command(p.hold_x, p.stiffness, p.damping, p.u_max, x1, x2)


def hold_drop(p: HoldParams, x1: Any) -> Any:
    return abs(x1 - p.hold_x)
