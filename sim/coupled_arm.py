"""The coupled rigid-body arm as a simulated plant, in the controller's units.

`arm_step(p, state, u, external, t0, dt) -> state` advances one arm over a control period with
the command held (ZOH), by RK4 or semi-implicit Euler over sub-steps, as `sim.models.integrate`
does for one joint. Per joint, in force units,

    τ = k u + T_ext(x, ẋ, t) − B ẋ        (then N·m through `ArmUnits`)

and q̈ = ABA(q, q̇, τ) from Pinocchio, so gravity, the pose-dependent inertia and the coupling
between joints come from the URDF, not from hand-written equations. ``external`` is the
operator model (master) or the per-joint walls (slave), as a function of the joint states.

The arm ships as `ARM7_URDF` (sim/data/arm7.urdf, docs/coupled-arm.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

from common.arm_model import ArmModel, ArmUnits, forward_dynamics

ARM7_URDF = str(Path(__file__).with_name("data") / "arm7.urdf")


class ArmState(NamedTuple):
    x_deg: np.ndarray        # joint positions relative to the home pose
    v_dps: np.ndarray


@dataclass(frozen=True, eq=False)
class CoupledArmPlant:
    """The true arm: its rigid body (gravity on or off), units, and joint friction."""
    arm: ArmModel
    units: ArmUnits
    damping: Any = 0.04          # viscous friction B per joint (force per deg/s)
    force_coeff: Any = 1.0       # true k
    substeps: int = 2
    method: str = "rk4"          # or "euler" (semi-implicit)


# the external torque on each joint (force units) at (positions, velocities, time)
External = Callable[[np.ndarray, np.ndarray, float], np.ndarray]


def arm_accel(p: CoupledArmPlant, x: np.ndarray, v: np.ndarray, ku: np.ndarray,
              f_ext: np.ndarray) -> np.ndarray:
    """ẍ (deg/s²) of every joint under k u and the external torques (force units)."""
    u = p.units
    tau = u.to_nm(ku + f_ext - p.damping * v)
    return u.accel_dps2(forward_dynamics(p.arm, u.q_rad(x), u.qd_rad_s(v), tau))


def arm_step(p: CoupledArmPlant, s: ArmState, u: np.ndarray, external: External, t0: float,
             dt: float) -> ArmState:
    """The arm over [t0, t0 + dt) with the command u (force units, per joint) held."""
    x, v = s
    ku = p.force_coeff * np.asarray(u, dtype=float)
    h = dt / p.substeps
    t = t0
    for _ in range(p.substeps):
        if p.method == "rk4":
            a1 = arm_accel(p, x, v, ku, external(x, v, t))
            xb, vb = x + 0.5 * h * v, v + 0.5 * h * a1
            a2 = arm_accel(p, xb, vb, ku, external(xb, vb, t + 0.5 * h))
            xc, vc = x + 0.5 * h * vb, v + 0.5 * h * a2
            a3 = arm_accel(p, xc, vc, ku, external(xc, vc, t + 0.5 * h))
            xd, vd = x + h * vc, v + h * a3
            a4 = arm_accel(p, xd, vd, ku, external(xd, vd, t + h))
            x = x + (h / 6.0) * (v + 2.0 * vb + 2.0 * vc + vd)
            v = v + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        else:
            v = v + h * arm_accel(p, x, v, ku, external(x, v, t))
            x = x + h * v
        t += h
    return ArmState(x, v)
