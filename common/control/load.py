"""The modelled load of an arm's joints, as a reaction-force observer subtracts it.

An estimator sees each joint as M_n ẍ + B_n ẋ = k u + T_f, so on an arm its lumped estimate
T̂ holds the contact force *and* everything else that acts on the joint: gravity −g(q) first of
all. A reaction-force observer removes the part it can model before the estimate becomes a
force channel:

    u_f = T̂ + modelled_load(q, q̇)          modelled_load = g(q) + friction(q̇), force units

(the load is the torque the joint must supply to hold the arm, so T̂ ≈ T_f − load and the sum is
the contact force alone). Without it the master's force channel carries the slave's weight.

The same load, divided by k, can be fed forward into the side's command (gravity compensation,
as leader arms do), so that neither arm sags and the operator does not carry the master either.
The estimator is updated with the applied command, feed-forward included, so its estimate stays
T_f − load either way.

`modelled_load` is pure in its arguments: Pinocchio's workspace inside `params.arm` is scratch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from common.arm_model import ArmModel, ArmUnits, gravity_nm


@dataclass(frozen=True, eq=False)
class LoadParams:
    """The side's model of its own arm: rigid body (with gravity, or without), units, and the
    identified friction per joint in force units (zero until it is measured). Friction set here
    replaces the estimator's own `nominal.coulomb`, which should then stay 0."""
    arm: ArmModel
    units: ArmUnits
    coulomb: Any = 0.0           # F̂_c per joint (force units)
    coulomb_band_dps: Any = 1.0  # |q̇| over which F̂_c sign(q̇) ramps through zero
    viscous: Any = 0.0           # viscous friction beyond the estimator's B_n (force per deg/s)


def modelled_load(p: LoadParams, q_deg: Any, qd_dps: Any) -> np.ndarray:
    """Per-joint torque (force units) the joints supply to hold the arm at q and overcome the
    modelled friction at q̇; positions and velocities in the controller's units."""
    load = p.units.to_units(gravity_nm(p.arm, p.units.q_rad(q_deg)))
    if np.any(p.coulomb):
        load = load + p.coulomb * np.clip(np.asarray(qd_dps) / p.coulomb_band_dps, -1.0, 1.0)
    if np.any(p.viscous):
        load = load + p.viscous * np.asarray(qd_dps)
    return load
