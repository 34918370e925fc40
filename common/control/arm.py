"""An arm's side step as one single-joint step per joint, on floats.

The same `side_step`, run joint by joint with each joint's own `SideParams` (`joint_configs`),
then gathered into arrays over the joints (one array call) for the message and the log. Every
joint's supervisor sees the same remote message and age, so all of them are in one phase with
one gain: the arm's. It is the processes' path for arms of up to `FLOAT_JOINTS_MAX` joints,
where it costs less per tick than the step over numpy arrays (docs/arm.md, `python -m
sim.bench.joint`); the two give the same numbers to rounding (tests/test_arm.py).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from common.config import Config, joint_configs
from common.control import side as sd
from common.control.estimators import EstimatorOutput
from common.control.role import Role
from common.packet import Packet

FLOAT_JOINTS_MAX = 3      # beyond this the step over numpy arrays is the cheaper (docs/arm.md)

_NE = len(EstimatorOutput._fields)


class ArmState(NamedTuple):
    """Each joint's `SideState`; the arm's phase and gain are any joint's (all agree)."""
    joints: tuple

    @property
    def phase(self) -> int:
        return self.joints[0].phase

    @property
    def gain(self) -> float:
        return self.joints[0].gain


def arm_params(cfg: Config, role: Role, dt: float | None = None) -> tuple[sd.SideParams, ...]:
    return tuple(sd.side_params(j, role, dt) for j in joint_configs(cfg))


def arm_init(ps: tuple[sd.SideParams, ...], x1: Any, x2: Any) -> ArmState:
    return ArmState(tuple(sd.side_init(p, a, b) for p, a, b in zip(ps, np.asarray(x1).tolist(),
                                                                    np.asarray(x2).tolist())))


def arm_restarted(ps: tuple[sd.SideParams, ...], s: ArmState, x1: Any) -> ArmState:
    return ArmState(tuple(sd.peer_restarted(p, js, a)
                          for p, js, a in zip(ps, s.joints, np.asarray(x1).tolist())))


def arm_step(ps: tuple[sd.SideParams, ...], s: ArmState, x1: Any, x2: Any,
             remote: Packet | None, remote_age_s: float | None, missed: int = 0
             ) -> tuple[ArmState, sd.SideOutput]:
    """`side_step` of every joint; the output's fields are arrays over the joints."""
    n = len(ps)
    rem: list = [None] * n
    if remote is not None:
        cols = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in remote))
        rem = [Packet(*r) for r in np.array(cols).reshape(6, n).T.tolist()]
    states, outs = [], []
    for p, js, a, b, r in zip(ps, s.joints, np.asarray(x1).tolist(), np.asarray(x2).tolist(), rem):
        js, o = sd.side_step(p, js, a, b, r, remote_age_s, missed)
        states.append(js)
        outs.append(o)
    rows = np.array([(o.u, o.u_raw, *o.packet, *o.est, *o.diag) for o in outs], dtype=float).T.copy()
    out = sd.SideOutput(rows[0], rows[1], Packet(*rows[2:8]), EstimatorOutput(*rows[8:8 + _NE]),
                        tuple(rows[8 + _NE:]), outs[0].event)
    return ArmState(tuple(states)), out


class Stepper(NamedTuple):
    """How a side steps: its parameters and the step's three functions."""
    params: Any
    init: Any               # (params, x1, x2) -> state
    step: Any               # (params, state, x1, x2, remote, remote_age_s, missed) -> (state, out)
    restarted: Any          # (params, state, x1) -> state
    kind: str


def stepper(cfg: Config, role: Role, dt: float | None = None) -> Stepper:
    """One joint: `side_step` on floats. An arm of up to `FLOAT_JOINTS_MAX` joints: `arm_step`
    (a float step per joint); a larger arm, or a coupled one (`arm.urdf`: its modelled load is
    one model of all its joints): `side_step` over numpy arrays of its joints."""
    if cfg.joints == 1 or cfg.joints > FLOAT_JOINTS_MAX or cfg.arm.urdf:
        return Stepper(sd.side_params(cfg, role, dt), sd.side_init, sd.side_step,
                       sd.peer_restarted, "floats" if cfg.joints == 1 else "numpy")
    return Stepper(arm_params(cfg, role, dt), arm_init, arm_step, arm_restarted, "joint floats")
