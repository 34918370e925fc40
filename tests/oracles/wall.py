"""The oracle of the slave's environment (the crate's `plant::env_force` on a wall,
common/core/src/plant.rs), written independently of the crate on floats and numpy arrays: a
unilateral Kelvin-Voigt wall, −(K_e (x − x_e) + D_e ẋ) while x > x_e, and it only pushes (never
pulls the joint back in as it leaves). ``p`` is the product's `WallParams` (sim/batch/models.py)."""

from __future__ import annotations

from typing import Any

import numpy as np


def wall_force(p: Any, x: Any, v: Any) -> Any:
    f = -(p.stiffness * (x - p.position) + p.damping * v)
    if type(x) is float:
        return min(f, 0.0) if x > p.position else 0.0
    return np.where(x > p.position, np.minimum(f, 0.0), 0.0)
