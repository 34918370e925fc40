"""The oracle of the operator model (43) with its desired positions (the crate's
`plant::operator_target` and `env_force`, common/core/src/plant.rs), written independently of
the crate: T_f(m) = K_h (x_h − x) − D_h ẋ while the operator acts, else 0, x_h(t) Table I's
(`table1`), a constant (`constant`, over (start_s, stop_s]) or a script's points joined by
straight lines (`script`), the profile scaled by `scale` and running `phase_s` later. ``p`` is
the product's `OperatorParams` (sim/batch/models.py) with one joint's values (floats)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def table1_target(t: float) -> float:
    """Table I's x_h(t) (deg), for 4 < t ≤ 14."""
    if 8.0 < t <= 10.0:
        return math.sin(math.pi * (t - 8.0)) + 5.76
    return -0.24 * (t - 9.0) ** 2 + 6.0


def operator_target(p: Any, t: float) -> tuple[bool, float]:
    """(acts, x_h) at time t."""
    t = t - p.phase_s
    if p.kind == "table1":
        acts, x_h = 4.0 < t <= 14.0, table1_target(t)
    elif p.kind == "constant":
        acts, x_h = p.start_s < t <= p.stop_s, p.target_deg
    elif p.kind == "script":
        acts = p.script_t[0] < t <= p.script_t[-1]
        x_h = float(np.interp(t, p.script_t, p.script_x))
    else:
        acts, x_h = False, 0.0
    return acts, x_h * p.scale


def operator_force(p: Any, x: Any, v: Any, t: float) -> Any:
    """T_f(m) of (43) at (x, ẋ, t)."""
    acts, x_h = operator_target(p, t)
    return p.stiffness * (x_h - x) - p.damping * v if acts else 0.0 * x
