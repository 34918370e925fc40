"""A rigid-body arm loaded from a URDF, and the one place its units meet the controller's.

The controller works per joint in degrees, deg/s and force units (the paper's units, in which
the estimator gains of Table II are tuned); Pinocchio works in radians, rad/s and N·m. `ArmUnits`
holds the whole conversion:

    x_deg   = (q_rad − home_rad) · DEG_PER_RAD           (positions relative to a home pose)
    v_dps   = qd_rad_s · DEG_PER_RAD
    tau_nm  = u · nm_per_unit                            (per joint)

`inertia_matched_units` picks ``nm_per_unit`` so that the inertia each joint feels at the home
pose is the nominal inertia M_n in the controller's units; each joint then looks, to its
estimator and its half of the law, like the single joint those were tuned on, and what is left
is the arm's coupling, its pose-dependent inertia and its gravity. The inertia matched is the
one a joint feels with every other joint free, 1 / (M(q)⁻¹)_jj, the smallest it can feel: a
disturbance observer whose nominal inertia exceeds the true one feeds acceleration back with
the wrong sign and goes unstable, while one below it stays stable (the other joints, held by
the law or by contact, only add inertia).

Pinocchio (PyPI `pin`) is imported when an arm is loaded, so that importing this module costs
nothing to a single-joint side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.errors import ConfigError

DEG_PER_RAD = 180.0 / math.pi
RAD_PER_DEG = math.pi / 180.0

# A working pose of the 7-DOF arm (deg): shoulder forward and out, elbow bent, wrist pitched,
# so that gravity loads every joint that carries weight (the default of `arm.home_deg`).
ARM7_HOME_DEG = (20.0, 20.0, 0.0, 60.0, 0.0, 20.0, 0.0)


@dataclass(frozen=True, eq=False)
class ArmModel:
    """A fixed-base chain of revolute joints: the Pinocchio model and its scratch data.

    ``data`` is Pinocchio's workspace; the functions here return copies, so callers see values,
    never the buffer."""
    model: Any
    data: Any
    names: tuple[str, ...]
    lower_rad: np.ndarray
    upper_rad: np.ndarray
    effort_nm: np.ndarray

    @property
    def n(self) -> int:
        return len(self.names)


def load_arm(urdf_path: str, gravity: bool = True) -> ArmModel:
    """The arm of a URDF file; gravity is −9.81 m/s² along the world's z, or off."""
    import pinocchio as pin      # lazy: only arms need it

    try:
        model = pin.buildModelFromUrdf(str(urdf_path))
    except (RuntimeError, ValueError, OSError) as err:
        raise ConfigError(f"arm urdf {str(urdf_path)!r} could not be loaded: {err}") from err
    if model.nq != model.nv:
        raise ConfigError(f"arm urdf {str(urdf_path)!r}: only revolute/prismatic joints are "
                          f"supported (nq={model.nq}, nv={model.nv})")
    if not gravity:
        model.gravity.linear = np.zeros(3)
    return ArmModel(model=model, data=model.createData(), names=tuple(model.names[1:]),
                    lower_rad=np.array(model.lowerPositionLimit, dtype=float),
                    upper_rad=np.array(model.upperPositionLimit, dtype=float),
                    effort_nm=np.array(model.effortLimit, dtype=float))


def gravity_nm(arm: ArmModel, q_rad: np.ndarray) -> np.ndarray:
    """g(q): the joint torques (N·m) that hold the arm still at q (Pinocchio's
    computeGeneralizedGravity; M(q) q̈ + C(q, q̇) q̇ + g(q) = τ)."""
    import pinocchio as pin
    return np.array(pin.computeGeneralizedGravity(arm.model, arm.data, q_rad))


def inverse_dynamics(arm: ArmModel, q_rad: np.ndarray, qd_rad_s: np.ndarray,
                     qdd_rad_s2: np.ndarray) -> np.ndarray:
    """τ (N·m) = M(q) q̈ + C(q, q̇) q̇ + g(q): Pinocchio's recursive Newton-Euler algorithm."""
    import pinocchio as pin
    return np.array(pin.rnea(arm.model, arm.data, q_rad, qd_rad_s, qdd_rad_s2))


def mass_matrix(arm: ArmModel, q_rad: np.ndarray) -> np.ndarray:
    """M(q) (kg·m²), symmetric (Pinocchio's CRBA fills the upper triangle)."""
    import pinocchio as pin
    m = np.array(pin.crba(arm.model, arm.data, q_rad))
    return np.triu(m) + np.triu(m, 1).T


def forward_dynamics(arm: ArmModel, q_rad: np.ndarray, qd_rad_s: np.ndarray,
                     tau_nm: np.ndarray) -> np.ndarray:
    """q̈ (rad/s²) under the joint torques τ (N·m): Pinocchio's articulated-body algorithm."""
    import pinocchio as pin
    return np.array(pin.aba(arm.model, arm.data, q_rad, qd_rad_s, tau_nm))


# -- units --------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class ArmUnits:
    """The controller's units of an arm's joints (see the module docstring)."""
    home_rad: np.ndarray          # the pose controller position 0 is, per joint
    nm_per_unit: np.ndarray       # N·m per force unit, per joint

    def q_rad(self, x_deg: Any) -> np.ndarray:
        return self.home_rad + np.asarray(x_deg, dtype=float) * RAD_PER_DEG

    def qd_rad_s(self, v_dps: Any) -> np.ndarray:
        return np.asarray(v_dps, dtype=float) * RAD_PER_DEG

    def x_deg(self, q_rad: Any) -> np.ndarray:
        return (np.asarray(q_rad, dtype=float) - self.home_rad) * DEG_PER_RAD

    def to_nm(self, u: Any) -> np.ndarray:
        return np.asarray(u, dtype=float) * self.nm_per_unit

    def to_units(self, tau_nm: Any) -> np.ndarray:
        return np.asarray(tau_nm, dtype=float) / self.nm_per_unit

    def accel_dps2(self, qdd_rad_s2: Any) -> np.ndarray:
        return np.asarray(qdd_rad_s2, dtype=float) * DEG_PER_RAD


def inertia_matched_units(arm: ArmModel, home_deg: Any, mass_n: float) -> ArmUnits:
    """Units in which the inertia joint j feels at home with the others free, I_j = 1 / (M⁻¹)_jj,
    reads as `mass_n` force units per deg/s²: I_j [kg·m²] · q̈ [deg/s²] · π/180 = mass_n · q̈ ·
    nm_per_unit."""
    home = np.asarray(home_deg, dtype=float) * RAD_PER_DEG
    if home.shape != (arm.n,):
        raise ConfigError(f"arm home_deg has {home.size} entries, the arm {arm.n} joints")
    outside = (home < arm.lower_rad - 1e-9) | (home > arm.upper_rad + 1e-9)
    if outside.any():
        j = int(np.argmax(outside))
        raise ConfigError(f"arm home_deg[{j}] = {home[j] * DEG_PER_RAD:g} is outside "
                          f"{arm.names[j]}'s limits [{arm.lower_rad[j] * DEG_PER_RAD:g}, "
                          f"{arm.upper_rad[j] * DEG_PER_RAD:g}] deg")
    felt = 1.0 / np.diag(np.linalg.inv(mass_matrix(arm, home)))
    return ArmUnits(home_rad=home, nm_per_unit=felt * RAD_PER_DEG / mass_n)
