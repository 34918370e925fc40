"""The coupled rigid-body arm as a simulated plant, in the controller's units.

`arm_step(p, state, u, t0, dt) -> state` advances one arm over a control period with the command
held (ZOH), by RK4 or semi-implicit Euler over sub-steps: the control core's
(`common/core/src/plant.rs`, `arm_step`), its joints the lanes of a crate `Plant`. Per joint, in
force units,

    τ = k u + T_ext(x, ẋ, t) − B ẋ        (then N·m through `ArmUnits`)

and q̈ = ABA(q, q̇, τ) from Pinocchio (`arm_accel`, which the crate calls back), so gravity, the
pose-dependent inertia and the coupling between joints come from the URDF, not from
hand-written equations. T_ext is each joint's environment in the crate: the operator model
(master), a wall each (slave), or nothing.

The arm ships as `ARM7_URDF` (sim/data/arm7.urdf, docs/coupled-arm.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from common.arm_model import ArmModel, ArmUnits, forward_dynamics
from common.control import batch as core

from sim.batch.models import OperatorParams, PlantParams, WallParams, joint_lanes

ARM7_URDF = str(Path(__file__).resolve().parents[1] / "data" / "arm7.urdf")


class ArmState(NamedTuple):
    x_deg: np.ndarray        # joint positions relative to the home pose
    v_dps: np.ndarray


@dataclass(frozen=True, eq=False)
class CoupledArmPlant:
    """The true arm: its rigid body (gravity on or off) and units, and its joints in the crate
    (`joint_lanes`: each joint's viscous friction B, true k and environment, the integrator)."""
    arm: ArmModel
    units: ArmUnits
    joints: Any


def coupled_arm(arm: ArmModel, units: ArmUnits, damping: Any = 0.04, force_coeff: Any = 1.0,
                substeps: int = 2, method: str = "rk4", operator: OperatorParams | None = None,
                wall: WallParams | None = None) -> CoupledArmPlant:
    """The arm with its joints' B (force per deg/s) and k, a value or one per joint, pushed by
    `operator` or `wall` (or nothing); RK4 or semi-implicit Euler ("euler") over `substeps`."""
    # the inertia is the rigid body's: the lanes' own mass does not enter the arm's step
    pp = PlantParams(math.nan, damping, force_coeff, 0.0)
    return CoupledArmPlant(arm, units, joint_lanes(pp, arm.n, method, substeps, operator, wall))


def arm_accel(p: CoupledArmPlant, x: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """ẍ (deg/s²) of every joint under the joint forces τ (force units): the rigid body's."""
    u = p.units
    return u.accel_dps2(forward_dynamics(p.arm, u.q_rad(x), u.qd_rad_s(v), u.to_nm(tau)))


def arm_step(p: CoupledArmPlant, s: ArmState, u: np.ndarray, t0: float, dt: float) -> ArmState:
    """The arm over [t0, t0 + dt) with the command u (force units, per joint) held."""
    x, v = core.arm_step(p.joints, s.x_deg, s.v_dps, np.asarray(u, dtype=float), t0, dt,
                         lambda x, v, tau: arm_accel(p, x, v, tau))
    return ArmState(x, v)


# -- a two-sided run of the coupled arm from a config ----------------------------------------------

def plant_of(cfg: Any, operator: OperatorParams | None = None,
             wall: WallParams | None = None) -> CoupledArmPlant:
    """One side's true arm from the config's `arm` keys (its own Pinocchio workspace), with each
    joint's `plant.damping` and `plant.force_coeff`, pushed by `operator` or `wall`."""
    from common.config import joint_configs
    from common.control.load import arm_units

    arm, units = arm_units(cfg)
    jcs = joint_configs(cfg)
    return coupled_arm(arm, units, np.array([j.plant.damping for j in jcs]),
                       np.array([j.plant.force_coeff for j in jcs]), cfg.sim.substeps,
                       cfg.sim.integrator, operator, wall)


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
    from sim.batch.models import operator_params, wall_params

    check_supported(cfg)
    dt = cfg.sim.dt_s
    n = cfg.joints
    jcs = joint_configs(cfg)
    pm = plant_of(cfg, operator=stack([operator_params(j) for j in jcs]))
    ps = plant_of(cfg, wall=stack([wall_params(j) for j in jcs]))
    spm, sps = (side_params(cfg, role, dt) for role in (MASTER, SLAVE))
    z = np.zeros(n)
    sm, ss = ArmState(z.copy(), z.copy()), ArmState(z.copy(), z.copy())
    stm = side_init(spm, z.copy(), z.copy(), phase=COUPLED)
    sts = side_init(sps, z.copy(), z.copy(), phase=COUPLED)
    metrics = OnlineMetrics(n, dt)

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
            metrics.add(sm.x_deg, ss.x_deg, sm.x_deg, pm.joints.force(sm.x_deg, sm.v_dps, t)[0],
                        ps.joints.force(ss.x_deg, ss.v_dps, t)[0], pkm.u_f, pks.u_f)
            if not (np.all(np.isfinite(sm.x_deg)) and np.all(np.isfinite(ss.x_deg))
                    and np.all(np.abs(sm.x_deg) <= 90.0) and np.all(np.abs(ss.x_deg) <= 90.0)):
                break                    # gone (metrics hold it): the arm is left where it fell
            sm = arm_step(pm, sm, outm.u, t, dt)
            ss = arm_step(ps, ss, outs.u, t, dt)
    per = metrics.result()
    return RunResult(cfg, {"joints": per}, None, {"m2s_loss": 0.0, "s2m_loss": 0.0}, joints=per)
