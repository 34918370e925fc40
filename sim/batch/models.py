"""The simulator's plant, operator, environment and measurement parameters from a config, and
the control core's plant built from them (`joint_lanes`).

The plant's equations are the crate's (common/core/src/plant.rs, through `common.control.batch`):
the batch simulator, the processes' simulated joint, the simulated CAN drives' rotor and the
coupled arm run them; the tests' references of them are in tests/oracles/. All in the paper's
units: degrees, deg/s, force units; parameters may be floats or arrays over joints or runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.config import Config
from common.control import batch as core

DEG_PER_RAD = 180.0 / math.pi


# -- operator (43) with Table I -----------------------------------------------------------------

@dataclass(frozen=True)
class OperatorParams:
    kind: str
    stiffness: Any
    damping: Any
    target_deg: Any
    start_s: Any
    stop_s: Any
    script_t: tuple = ()
    script_x: tuple = ()
    scale: Any = 1.0          # x_h is the profile's times this
    phase_s: Any = 0.0        # the profile runs this much later


def operator_params(cfg: Config) -> OperatorParams:
    o = cfg.operator
    return OperatorParams(o.kind, o.stiffness, o.damping, o.target_deg, o.start_s, o.stop_s,
                          tuple(float(q[0]) for q in o.script), tuple(float(q[1]) for q in o.script),
                          o.scale, o.phase_s)


# -- environment: unilateral Kelvin-Voigt wall ---------------------------------------------------

@dataclass(frozen=True)
class WallParams:
    position: Any
    stiffness: Any
    damping: Any


def wall_params(cfg: Config) -> WallParams:
    e = cfg.env
    return WallParams(e.wall_position, e.stiffness, e.damping)


# -- plant (1) ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class PlantParams:
    mass: Any
    damping: Any          # all viscous friction of the true joint
    force_coeff: Any      # the true k, torque-constant error included
    coulomb: Any
    cogging: Any = 0.0    # ripple amplitude
    cogging_period_deg: Any = 4.0
    load: Any = 0.0       # constant load (gravity-like)


# the crate's columns of each parameter set, in its order (common/control/batch.py's `Plant`)
PLANT_FIELDS = ("mass", "damping", "force_coeff", "coulomb", "cogging", "cogging_period_deg", "load")
OPERATOR_FIELDS = ("stiffness", "damping", "target_deg", "start_s", "stop_s", "scale", "phase_s")
WALL_FIELDS = ("position", "stiffness", "damping")


def joint_lanes(pp: PlantParams, n: int, method: str = "rk4", substeps: int = 2,
                operator: OperatorParams | None = None, wall: WallParams | None = None) -> Any:
    """The crate's `Plant` of n joints (each field of the parameters a value, or one per
    joint), each pushed by the operator model (`operator`), or by its wall (`wall`), or by
    nothing; RK4 or semi-implicit Euler ("euler") over `substeps`."""
    if operator is not None and wall is not None:
        raise ValueError("a joint's environment is the operator or a wall, not both")
    op = operator or OperatorParams("none", 0.0, 0.0, 0.0, 0.0, 0.0)
    wp = wall or WallParams(0.0, 0.0, 0.0)
    return core.Plant(n, 0 if wall is not None else n, columns(pp, PLANT_FIELDS), op.kind,
                      (list(op.script_t), list(op.script_x)), columns(op, OPERATOR_FIELDS),
                      columns(wp, WALL_FIELDS), method, substeps)


def columns(p: Any, names: tuple[str, ...]) -> tuple:
    """The crate's columns of `names`: a float each, or a float64 array over the joints."""
    return tuple(np.asarray(v, dtype=float) if np.ndim(v) else float(v)
                 for v in (getattr(p, f) for f in names))


def plant_params(cfg: Config) -> PlantParams:
    p = cfg.plant
    damping = p.damping + p.viscous_extra if p.viscous_extra else p.damping
    k = p.force_coeff * (1.0 + p.force_coeff_error) if p.force_coeff_error else p.force_coeff
    return PlantParams(p.mass, damping, k, p.coulomb, p.cogging, p.cogging_period_deg, p.load)


# -- measurement --------------------------------------------------------------------------------

P_FIELD_BITS, V_FIELD_BITS = 16, 12     # the MIT reply's (common.motors.protocols.mit.codec; plant.rs)


@dataclass(frozen=True)
class MeasureParams:
    quantized: bool
    resolution_deg: Any   # one encoder count at the joint
    alpha: Any            # low-pass coefficient per sample
    fields: bool = False  # through the MIT reply's 16/12-bit fields
    p_max_deg: Any = 0.0
    v_max_dps: Any = 0.0
    delay_samples: int = 0


def measure_params(cfg: Config) -> MeasureParams:
    m = cfg.measurement
    quantized = m.mode in ("quantized", "realistic")
    res = 360.0 / (m.counts_per_rev * m.gear_ratio)
    alpha = 1.0 - math.exp(-2.0 * math.pi * m.velocity_cutoff_hz * cfg.sim.dt_s)
    p_max = v_max = 0.0
    if m.fields != "none":
        from common.motors.protocols.mit.codec import PROFILES    # pure module
        lim = PROFILES[m.fields].limits
        if m.fields == cfg.can.profile:
            # the drive's ranges are what the config packs with (its registers: can.*)
            lim = PROFILES[m.fields].with_limits(p_max=cfg.can.p_max_rad,
                                                 v_max=cfg.can.v_max_rad_s).limits
        p_max, v_max = lim.p_max * DEG_PER_RAD, lim.v_max * DEG_PER_RAD
    return MeasureParams(quantized, res, alpha, m.fields != "none", p_max, v_max,
                         m.delay_samples)
