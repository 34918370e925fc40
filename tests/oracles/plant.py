"""The oracle of the joint (1) and of its integration over one control period (the crate's
`plant::accel`, `Plant::step` and, over a coupled arm's rigid body, `arm_step`,
common/core/src/plant.rs), written independently of the crate on Python floats and numpy arrays
alike: ẍ = (k u + T_f − B ẋ − F_c sign(ẋ) + cogging(x) +
load) / M, the command held (ZOH), RK4 or semi-implicit Euler over sub-steps. ``p`` is the
product's `PlantParams` (sim/batch/models.py); the external force T_f a function of (x, ẋ, t)
(`oracles.operator`, `oracles.wall`)."""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from oracles.ops import ops


def plant_accel(p: Any, x: Any, v: Any, u: Any, f_ext: Any) -> Any:
    """ẍ of (1), the cogging ripple −A sin(2π x / period)."""
    sign = ops(v)[0]
    cogging = -p.cogging * np.sin((2.0 * math.pi) * x / p.cogging_period_deg)
    return (p.force_coeff * u + f_ext - p.damping * v - p.coulomb * sign(v) + cogging + p.load) / p.mass


def integrate(p: Any, x: Any, v: Any, u: Any, force: Callable[[Any, Any, float], Any],
              t0: float, dt: float, substeps: int, method: str,
              accel: Callable[..., Any] = plant_accel) -> tuple[Any, Any]:
    """(x, ẋ) after [t0, t0 + dt) under the command u held, pushed by force(x, ẋ, t);
    `accel(p, x, ẋ, u, T_f)` the joint's ẍ ((1), or a coupled arm's rigid body)."""
    h = dt / substeps
    t = t0
    for _ in range(substeps):
        if method == "rk4":
            a1 = accel(p, x, v, u, force(x, v, t))
            xb, vb = x + 0.5 * h * v, v + 0.5 * h * a1
            a2 = accel(p, xb, vb, u, force(xb, vb, t + 0.5 * h))
            xc, vc = x + 0.5 * h * vb, v + 0.5 * h * a2
            a3 = accel(p, xc, vc, u, force(xc, vc, t + 0.5 * h))
            xd, vd = x + h * vc, v + h * a3
            a4 = accel(p, xd, vd, u, force(xd, vd, t + h))
            x, v = x + h / 6.0 * (v + 2.0 * vb + 2.0 * vc + vd), v + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        elif method == "euler":
            v = v + h * accel(p, x, v, u, force(x, v, t))
            x = x + h * v
        else:
            raise ValueError(f"no integrator {method!r}")
        t += h
    return x, v
