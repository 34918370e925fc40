"""The coupled rigid-body arm as a simulated plant, in the controller's units.

`arm_step(p, state, u, external, t0, dt) -> state` advances one arm over a control period with
the command held (ZOH), by RK4 or semi-implicit Euler over sub-steps, as `sim.batch.models.integrate`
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

ARM7_URDF = str(Path(__file__).resolve().parents[1] / "data" / "arm7.urdf")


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


# -- a two-sided run of the coupled arm from a config ----------------------------------------------

def plant_of(cfg: Any) -> CoupledArmPlant:
    """One side's true arm from the config's `arm` keys (its own Pinocchio workspace), with each
    joint's `plant.damping` and `plant.force_coeff`."""
    from common.config import joint_configs
    from common.control.load import arm_units

    arm, units = arm_units(cfg)
    jcs = joint_configs(cfg)
    return CoupledArmPlant(arm, units, np.array([j.plant.damping for j in jcs]),
                           np.array([j.plant.force_coeff for j in jcs]), cfg.sim.substeps,
                           cfg.sim.integrator)


def check_supported(cfg: Any) -> None:
    """The coupled arm runs at zero delay with exact measurements (the batch simulator's link
    and sensor models are over independent joints): anything else is refused, naming the key."""
    from common.errors import ConfigError

    for d in ("m2s", "s2m"):
        ch = getattr(cfg.link, d)
        for key in ("delay_ms", "jitter_ms", "loss"):
            if getattr(ch, key):
                raise ConfigError(f"config key 'link.{d}.{key}' = {getattr(ch, key)!r}: the "
                                  f"coupled arm (arm.urdf) is simulated at zero delay, no loss")
    if cfg.measurement.mode != "exact" or cfg.measurement.fields != "none":
        raise ConfigError(f"config key 'measurement.mode' = {cfg.measurement.mode!r}: the "
                          f"coupled arm (arm.urdf) is simulated with exact measurements")


def run_coupled(cfg: Any) -> Any:
    """Both sides of an arm of `cfg.joints` joints on the coupled arm of `arm.urdf`, each side
    the project's side step over its joints (`side_params`, the processes' own), exchanging
    packets of the same sample; the operator model on every master joint, each slave joint's own
    wall. A `sim.batch.experiment.RunResult` with one metrics dict per joint."""
    from common.config import joint_configs
    from common.control.side import COUPLED, side_init, side_load, side_packet, side_params, side_step
    from common.control.stack import stack
    from master_side.role import MASTER
    from slave_side.role import SLAVE

    from sim.batch.experiment import RunResult
    from sim.batch.metrics import OnlineMetrics
    from sim.batch.models import operator_force, operator_params, wall_force, wall_params

    check_supported(cfg)
    dt = cfg.sim.dt_s
    n = cfg.joints
    jcs = joint_configs(cfg)
    op = stack([operator_params(j) for j in jcs])
    wp = stack([wall_params(j) for j in jcs])
    pm, ps = plant_of(cfg), plant_of(cfg)
    spm, sps = (side_params(cfg, role, dt) for role in (MASTER, SLAVE))
    z = np.zeros(n)
    sm, ss = ArmState(z.copy(), z.copy()), ArmState(z.copy(), z.copy())
    stm = side_init(spm, z.copy(), z.copy(), phase=COUPLED)
    sts = side_init(sps, z.copy(), z.copy(), phase=COUPLED)
    metrics = OnlineMetrics(n, dt)

    def f_op(x: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
        return np.broadcast_to(operator_force(op, x, v, t), x.shape)

    def f_wall(x: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
        return np.broadcast_to(wall_force(wp, x, v), x.shape)

    with np.errstate(all="ignore"):
        for k in range(int(round(cfg.sim.duration_s / dt))):
            t = k * dt
            # the crate's step of each side with the other's packet of the same sample (as the
            # batch simulator exchanges them), each side's load evaluated once for both calls
            lm, ls = side_load(spm, stm, sm.x_deg, sm.v_dps), side_load(sps, sts, ss.x_deg, ss.v_dps)
            pkm = side_packet(spm, stm, sm.x_deg, sm.v_dps, lm)
            pks = side_packet(sps, sts, ss.x_deg, ss.v_dps, ls)
            stm, outm = side_step(spm, stm, sm.x_deg, sm.v_dps, pks, 0.0, load=lm)
            sts, outs = side_step(sps, sts, ss.x_deg, ss.v_dps, pkm, 0.0, load=ls)
            metrics.add(sm.x_deg, ss.x_deg, sm.x_deg, f_op(sm.x_deg, sm.v_dps, t),
                        f_wall(ss.x_deg, ss.v_dps, t), pkm.u_f, pks.u_f)
            if not (np.all(np.isfinite(sm.x_deg)) and np.all(np.isfinite(ss.x_deg))
                    and np.all(np.abs(sm.x_deg) <= 90.0) and np.all(np.abs(ss.x_deg) <= 90.0)):
                break                    # gone (metrics hold it): the arm is left where it fell
            sm = arm_step(pm, sm, outm.u, f_op, t, dt)
            ss = arm_step(ps, ss, outs.u, f_wall, t, dt)
    per = metrics.result()
    return RunResult(cfg, {"joints": per}, None, {"m2s_loss": 0.0, "s2m_loss": 0.0}, joints=per)
