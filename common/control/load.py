"""The modelled load of an arm's joints, as a reaction-force observer subtracts it.

An estimator sees each joint as M_n ẍ + B_n ẋ = k u + T_f, so on an arm its lumped estimate
T̂ holds the contact force *and* everything else that acts on the joint: gravity −g(q) first of
all. A reaction-force observer removes the part it can model before the estimate becomes a
force channel. `modelled_load` = g(q) + friction(q̇), in force units, is the torque the joints
supply to hold the arm; there are two places to remove it:

- at the estimator's input (what a side should do): the estimator is updated with the applied
  command minus the load, u − load / k, so the model it integrates already holds the weight and
  its estimate u_f is the contact force alone, with no lag on the weight;
- after the estimate: u_f = T̂ + load. The same at rest, but T̂ follows the load through the
  estimator's bandwidth while the load itself is added at once, so the force channel carries
  the load's high-pass part whenever the arm moves (docs/coupled-arm.md measures both).

Without either, the master's force channel carries the slave's weight.

The same load, divided by k, is fed forward into the side's command (gravity compensation, as
leader arms do), so that neither arm sags and the operator does not carry the master either.

`modelled_load` is pure in its arguments: Pinocchio's workspace inside `params.arm` is scratch.
`arm_units(cfg)` and `load_params(cfg)` build the arm, its units and this model from the
config's `arm` keys, for a side and for the simulated plant alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from common.arm_model import (ARM7_HOME_DEG, ArmModel, ArmUnits, gravity_nm, inertia_matched_units,
                              inverse_dynamics, load_arm)
from common.config import Config
from common.errors import ConfigError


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
    mass_n: Any = 0.0025         # the estimators' nominal inertia (with an acceleration only)


def modelled_load(p: LoadParams, q_deg: Any, qd_dps: Any, qdd_dps2: Any = None) -> np.ndarray:
    """Per-joint torque (force units) the joints supply to hold the arm at q and overcome the
    modelled friction at q̇; positions and velocities in the controller's units.

    Given an acceleration, also the rest of the arm's modelled dynamics that each joint's
    estimator does not model itself: Coriolis and centrifugal torques, and M(q) q̈ less the
    nominal M_n ẍ_j the estimator already holds (`mass_n`), the inertial coupling between
    joints."""
    u = p.units
    if qdd_dps2 is None:
        load = u.to_units(gravity_nm(p.arm, u.q_rad(q_deg)))
    else:
        tau = inverse_dynamics(p.arm, u.q_rad(q_deg), u.qd_rad_s(qd_dps), u.qd_rad_s(qdd_dps2))
        load = u.to_units(tau) - p.mass_n * np.asarray(qdd_dps2)
    if np.any(p.coulomb):
        load = load + p.coulomb * np.clip(np.asarray(qd_dps) / p.coulomb_band_dps, -1.0, 1.0)
    if np.any(p.viscous):
        load = load + p.viscous * np.asarray(qd_dps)
    return load


def arm_units(cfg: Config) -> tuple[ArmModel, ArmUnits]:
    """The arm of `arm.urdf` (gravity per `arm.gravity`; its own Pinocchio workspace) and the
    units matched to the nominal inertia at `arm.home_deg`. ConfigError when the arm's joints
    are not the side's."""
    a = cfg.arm
    arm = load_arm(a.urdf, gravity=a.gravity)
    if arm.n != cfg.joints:
        raise ConfigError(f"config key 'arm.urdf': {a.urdf!r} has {arm.n} joints, the side "
                          f"joints = {cfg.joints}")
    home = a.home_deg or (ARM7_HOME_DEG if arm.n == len(ARM7_HOME_DEG) else [0.0] * arm.n)
    return arm, inertia_matched_units(arm, home, cfg.nominal.mass)


def load_params(cfg: Config) -> LoadParams | None:
    """The side's modelled load per `arm.load_model`, or None (no arm, or "none")."""
    if not cfg.arm.urdf or cfg.arm.load_model == "none":
        return None
    arm, units = arm_units(cfg)
    return LoadParams(arm, units, mass_n=cfg.nominal.mass)
