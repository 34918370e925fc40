"""The simulator's plant, operator, environment and measurement parameters from a config, and
the plant's Python forms the arm studies still integrate (and the tests' oracle of the simulated
CAN drive's rotor, tests/test_drive_rotor.py).

The batch simulator and the processes' simulated joint run the control core's plant and sensor
(common/core/src/plant.rs, through `common.control.batch`), built from these parameters. All in
the paper's units: degrees, deg/s, force units. Every function here works on floats or on numpy
arrays; parameters may be floats or arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from common.config import Config

DEG_PER_RAD = 180.0 / math.pi


# -- operator (43) with Table I -----------------------------------------------------------------

def table1_target(t: float) -> float:
    """The operator's desired position x_h(t) of Table I (deg), for 4 < t ≤ 14."""
    if 8.0 < t <= 10.0:
        return math.sin(math.pi * (t - 8.0)) + 5.76
    return -0.24 * (t - 9.0) ** 2 + 6.0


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


def operator_target(p: OperatorParams, t: float) -> tuple[Any, Any]:
    """(active, x_h) at time t: whether the operator acts and where it wants to be; each
    joint's profile scaled by `scale` and delayed by `phase_s` (arrays over the joints of an
    arm, or over runs)."""
    # one joint's floats first: the real-time plant asks four times a period (two isinstance
    # checks were a third of this call)
    if not (type(p.phase_s) is float and type(p.scale) is float) and (
            isinstance(p.phase_s, np.ndarray) or isinstance(p.scale, np.ndarray)):
        return _operator_target_joints(p, t)
    if p.phase_s != 0.0:
        t = t - p.phase_s
    active, x_h = _operator_profile(p, t)
    return active, (x_h * p.scale if p.scale != 1.0 else x_h)


def _operator_target_joints(p: OperatorParams, t: float) -> tuple[Any, Any]:
    """`operator_target` where the joints differ in phase or scale: (active, x_h) arrays."""
    tt = t - np.asarray(p.phase_s, dtype=float) + np.zeros(np.shape(p.scale))
    if p.kind == "table1":
        active = (tt > 4.0) & (tt <= 14.0)
        bump = (tt > 8.0) & (tt <= 10.0)
        x = np.where(bump, np.sin(np.pi * (tt - 8.0)) + 5.76, -0.24 * (tt - 9.0) ** 2 + 6.0)
    elif p.kind == "constant":
        active = (tt > p.start_s) & (tt <= p.stop_s)
        x = np.broadcast_to(np.asarray(p.target_deg, dtype=float), tt.shape)
    elif p.kind == "script":
        active = (tt > p.script_t[0]) & (tt <= p.script_t[-1])
        x = np.interp(tt, p.script_t, p.script_x)
    else:
        active = np.zeros(tt.shape, dtype=bool)
        x = np.zeros(tt.shape)
    return active * 1.0, np.where(active, x * p.scale, 0.0) if p.kind != "constant" else x * p.scale


def _operator_profile(p: OperatorParams, t: float) -> tuple[Any, Any]:
    if p.kind == "table1":
        active = 4.0 < t <= 14.0
        return (1.0 if active else 0.0), (table1_target(t) if active else 0.0)
    if p.kind == "constant":
        active = (t > p.start_s) & (t <= p.stop_s)
        return active * 1.0, p.target_deg
    if p.kind == "script":
        if not (p.script_t[0] < t <= p.script_t[-1]):
            return 0.0, 0.0
        return 1.0, float(np.interp(t, p.script_t, p.script_x))
    return 0.0, 0.0


def operator_force(p: OperatorParams, x: Any, v: Any, t: float,
                   target: tuple[Any, Any] | None = None) -> Any:
    """T_f(m) of (43): K_h (x_h − x) − D_h v while the operator acts, else 0; `target`: the
    `operator_target(p, t)` a caller already has (an integrator asks for one t several times)."""
    active, x_h = operator_target(p, t) if target is None else target
    return active * (p.stiffness * (x_h - x) - p.damping * v)


# -- environment: unilateral Kelvin-Voigt wall ---------------------------------------------------

@dataclass(frozen=True)
class WallParams:
    position: Any
    stiffness: Any
    damping: Any


def wall_params(cfg: Config) -> WallParams:
    e = cfg.env
    return WallParams(e.wall_position, e.stiffness, e.damping)


def wall_force(p: WallParams, x: Any, v: Any) -> Any:
    """T_f(s): −(K_e (x − x_e) + D_e v) while x > x_e and that is ≤ 0 (the wall only pushes)."""
    pen = x - p.position
    f = -(p.stiffness * pen + p.damping * v)
    if type(x) is float:
        return f if (pen > 0.0 and f <= 0.0) else 0.0
    return np.where(pen > 0.0, np.minimum(f, 0.0), 0.0)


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


def plant_params(cfg: Config) -> PlantParams:
    p = cfg.plant
    damping = p.damping + p.viscous_extra if p.viscous_extra else p.damping
    k = p.force_coeff * (1.0 + p.force_coeff_error) if p.force_coeff_error else p.force_coeff
    return PlantParams(p.mass, damping, k, p.coulomb, p.cogging, p.cogging_period_deg, p.load)


def cogging_force(p: PlantParams, x: Any) -> Any:
    """The cogging ripple on the joint at position x: −A sin(2π x / period)."""
    return -p.cogging * np.sin((2.0 * math.pi) * x / p.cogging_period_deg)


def plant_accel(p: PlantParams, v: Any, u: Any, f_ext: Any, x: Any = 0.0) -> Any:
    """ẍ of (1): (k u + T_f − B ẋ − F_c sign(ẋ) + cogging(x) + load) / M."""
    a = p.force_coeff * u + f_ext - p.damping * v + p.load
    if type(v) is float:
        if p.coulomb:
            a -= p.coulomb * (1.0 if v > 0 else (-1.0 if v < 0 else 0.0))
        if p.cogging:
            a += float(cogging_force(p, x))
    else:
        if np.any(p.coulomb):
            a = a - p.coulomb * np.sign(v)
        if np.any(p.cogging):
            a = a + cogging_force(p, x)
    return a / p.mass


def integrate(p: PlantParams, x: Any, v: Any, u: Any, force: Callable[[Any, Any, float], Any],
              t0: float, dt: float, substeps: int, method: str) -> tuple[Any, Any]:
    """Advance the plant over one control period with the command held (ZOH)."""
    h = dt / substeps
    t = t0
    for _ in range(substeps):
        if method == "rk4":
            a1 = plant_accel(p, v, u, force(x, v, t), x)
            xb, vb = x + 0.5 * h * v, v + 0.5 * h * a1
            a2 = plant_accel(p, vb, u, force(xb, vb, t + 0.5 * h), xb)
            xc, vc = x + 0.5 * h * vb, v + 0.5 * h * a2
            a3 = plant_accel(p, vc, u, force(xc, vc, t + 0.5 * h), xc)
            xd, vd = x + h * vc, v + h * a3
            a4 = plant_accel(p, vd, u, force(xd, vd, t + h), xd)
            x = x + (h / 6.0) * (v + 2.0 * vb + 2.0 * vc + vd)
            v = v + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        else:  # semi-implicit Euler
            v = v + h * plant_accel(p, v, u, force(x, v, t), x)
            x = x + h * v
        t += h
    return x, v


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


def quantize(p: MeasureParams, x: Any) -> Any:
    return np.round(x / p.resolution_deg) * p.resolution_deg
