"""A two-sided run of N joints per side, on the coupled URDF arm or on independent joints.

A loop of its own, for the load-handling alternatives the side step does not offer (where the
modelled load leaves the estimate, with or without feed-forward, its dynamics a sample late):
per control sample both sides call the crate's estimators over arrays of joints (master and
slave stacked, one call), each role's half of the law (16) and the saturation (the crate's,
`common.control.law`), and, on the arm, the modelled load (`common.control.load`) that is taken
out of each side's force estimate and fed forward into its command (gravity compensation). The
exchange is the batch simulator's at zero delay: each side uses the other's packet of the same
sample.

The reference experiment generalised: the operator model (43) drives every master joint along
Table I, scaled and phase-shifted per joint so the joints differ, and each slave joint meets its
own Kelvin-Voigt wall. The same run on independent joints (each the paper's plant) is the
baseline the arm is measured against (docs/coupled-arm.md).

`teleop study arm` (sim/studies/arm.py) runs every case of `CASES` and prints the comparison.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from common.arm_model import ARM7_HOME_DEG, inertia_matched_units, load_arm
from common.control.estimators import EstimatorParams, make_estimator
from common.control.law import LawParams, half, saturate
from common.control.load import LoadParams, modelled_load

from sim.batch.coupled_arm import ARM7_URDF, ArmState, CoupledArmPlant, arm_step
from sim.batch.metrics import DEG_BOUND, OnlineMetrics
from sim.batch.models import PlantParams, WallParams, integrate, table1_target, wall_force



@dataclass(frozen=True)
class ArmRun:
    """One run. ``plant``: "arm" (the URDF arm) or "independent" (the paper's joint, N times)."""
    plant: str = "arm"
    gravity: bool = True
    # where the modelled load leaves the force estimate: "input" (the estimators are driven by
    # the command minus the load, so their estimate never holds it), "output" (added to the
    # estimate after it), or "none"
    subtract: str = "input"
    feedforward: bool = True     # the modelled load fed forward into the command
    # the modelled load also holds the arm's inertial coupling and Coriolis torques (input
    # subtraction only), from the measured velocity's difference over the last sample: "last"
    # uses it for the coming step; "interval" also re-runs the estimator's last step with it,
    # the interval that difference belongs to; "none" leaves the dynamics out
    inertial: str = "none"
    urdf: str = ARM7_URDF
    home_deg: tuple = ARM7_HOME_DEG
    estimator: str = "asmado"
    duration_s: float = 20.0
    table_start_s: float = 0.0   # Table I time at the run's start
    settle_s: float = 0.5        # metrics from this time on: the estimators start at zero while
                                 # the arm already weighs on them, as a side does before coupling
    dt_s: float = 0.001
    substeps: int = 2
    integrator: str = "rk4"
    scale_min: float = 0.7       # operator amplitude: joint 0 at 1, the last at this
    phase_max_s: float = 0.5     # operator lag: joint 0 at 0, the last at this
    wall_deg: float = 3.0
    wall_stiffness: float = 200.0
    wall_damping: float = 0.05
    op_stiffness: float = 1.0
    op_damping: float = 0.5
    mass_n: float = 0.0025       # the estimators' and the independent joints' M_n (and B_n)
    damping_n: float = 0.04


SUBTRACT = ("input", "output", "none")
INERTIAL = ("none", "last", "interval")


def _operator(r: ArmRun, n: int) -> tuple[np.ndarray, np.ndarray]:
    f = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    return 1.0 - (1.0 - r.scale_min) * f, r.phase_max_s * f


def run_arm(r: ArmRun) -> dict[str, Any]:
    """Simulate one run; per-joint and pooled metrics (`sim.batch.metrics` names)."""
    est = make_estimator(r.estimator)
    ep = EstimatorParams(mass=r.mass_n, damping=r.damping_n)
    law = LawParams()
    arm_m = load_arm(r.urdf, gravity=r.gravity)          # the two true arms
    arm_s = load_arm(r.urdf, gravity=r.gravity)
    n = arm_m.n
    units = inertia_matched_units(arm_m, r.home_deg, r.mass_n)
    if r.plant == "arm":
        pm = CoupledArmPlant(arm_m, units, r.damping_n, 1.0, r.substeps, r.integrator)
        ps = replace(pm, arm=arm_s)
        u_max = np.tile(units.to_units(arm_m.effort_nm), 2)   # each motor's torque limit
    elif r.plant == "independent":
        pj = PlantParams(mass=r.mass_n, damping=r.damping_n, force_coeff=1.0, coulomb=0.0)
        u_max = law.u_max
    else:
        raise ValueError(f"plant {r.plant!r} is not one of arm, independent")
    if r.inertial not in INERTIAL:
        raise ValueError(f"inertial {r.inertial!r} is not one of {', '.join(INERTIAL)}")
    if r.inertial != "none" and r.subtract != "input":
        raise ValueError("inertial needs subtract = 'input'")
    if r.subtract not in SUBTRACT:
        raise ValueError(f"subtract {r.subtract!r} is not one of {', '.join(SUBTRACT)}")
    use_load = r.plant == "arm" and (r.gravity or r.inertial != "none") and (
        r.subtract != "none" or r.feedforward)
    lp = (LoadParams(load_arm(r.urdf, gravity=r.gravity), units, mass_n=r.mass_n)
          if use_load else None)

    scale, phase = _operator(r, n)
    wp = WallParams(r.wall_deg, r.wall_stiffness, r.wall_damping)

    def op_target(t: float) -> tuple[np.ndarray, np.ndarray]:
        tt = r.table_start_s + t - phase
        active = (tt > 4.0) & (tt <= 14.0)
        xh = np.array([table1_target(float(a)) for a in tt]) * scale
        return active * 1.0, np.where(active, xh, 0.0)

    def f_op(x: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
        active, xh = op_target(t)
        return active * (r.op_stiffness * (xh - x) - r.op_damping * v)

    def f_wall(x: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
        return wall_force(wp, x, v)

    def f_both(x: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
        return np.concatenate([f_op(x[:n], v[:n], t), f_wall(x[n:], v[n:], t)])

    z = np.zeros(n)
    sm, ss = ArmState(z.copy(), z.copy()), ArmState(z.copy(), z.copy())
    es = est.init(ep, np.zeros(2 * n), np.zeros(2 * n))
    metrics = OnlineMetrics(n, r.dt_s)
    steps = int(round(r.duration_s / r.dt_s))
    load = load_est = np.zeros(2 * n)
    x2_prev = np.zeros(2 * n)
    es_prev = o_prev = x1_prev = u_prev = None
    unstable: float | None = None     # when a joint left ±1 rad
    with np.errstate(all="ignore"):
        for k in range(steps):
            t = k * r.dt_s
            x1 = np.concatenate([sm.x_deg, ss.x_deg])    # exact measurement
            x2 = np.concatenate([sm.v_dps, ss.v_dps])
            if lp is not None and r.inertial != "none":
                acc = (x2 - x2_prev) / r.dt_s
            if lp is not None and r.inertial == "interval" and k > 0:
                redo = np.concatenate([modelled_load(lp, x1_prev[:n], x2_prev[:n], acc[:n]),
                                       modelled_load(lp, x1_prev[n:], x2_prev[n:], acc[n:])])
                es = est.update(ep, es_prev, o_prev, x1_prev, x2_prev,
                                u_prev - redo / law.force_coeff, r.dt_s)
            o = est.output(ep, es, x1, x2)
            if lp is not None and r.inertial != "none":
                # only gravity feeds forward; the dynamics part only drives the estimators
                # (fed forward, M(q) q̈ of a measured q̈ is positive acceleration feedback)
                load_est = np.concatenate([modelled_load(lp, sm.x_deg, sm.v_dps, acc[:n]),
                                           modelled_load(lp, ss.x_deg, ss.v_dps, acc[n:])])
                load = np.concatenate([modelled_load(lp, sm.x_deg, sm.v_dps),
                                       modelled_load(lp, ss.x_deg, ss.v_dps)])
            elif lp is not None:
                load = load_est = np.concatenate([modelled_load(lp, sm.x_deg, sm.v_dps),
                                                  modelled_load(lp, ss.x_deg, ss.v_dps)])
            uf = o.u_f + load if r.subtract == "output" else o.u_f
            um = half("master", law, sm.x_deg, sm.v_dps, ss.x_deg, ss.v_dps, uf[n:])
            us = half("slave", law, ss.x_deg, ss.v_dps, sm.x_deg, sm.v_dps, uf[:n])
            u_raw = np.concatenate([um, us])
            if r.feedforward:
                u_raw = u_raw + load / law.force_coeff
            u = saturate(u_raw, u_max)
            u_est = u - load_est / law.force_coeff if r.subtract == "input" else u
            es_prev, o_prev, x1_prev, x2_prev, u_prev = es, o, x1, x2, u
            es = est.update(ep, es, o, x1, x2, u_est, r.dt_s)
            fm, fs = f_op(sm.x_deg, sm.v_dps, t), f_wall(ss.x_deg, ss.v_dps, t)
            if t >= r.settle_s:
                metrics.add(sm.x_deg, ss.x_deg, sm.x_deg, fm, fs, uf[:n], uf[n:])
            if not np.all(np.abs(x1) <= DEG_BOUND) or not np.all(np.isfinite(uf)):
                unstable = t
                break
            if r.plant == "arm":
                sm = arm_step(pm, sm, u[:n], f_op, t, r.dt_s)
                ss = arm_step(ps, ss, u[n:], f_wall, t, r.dt_s)
            else:
                x, v = integrate(pj, x1, x2, u, f_both, t, r.dt_s, r.substeps, r.integrator)
                sm, ss = ArmState(x[:n], v[:n]), ArmState(x[n:], v[n:])
    per_joint = metrics.result()
    pooled = {key: _pool([m[key] for m in per_joint])
              for key in ("force_estimation_error_rms", "force_estimation_error_rms_master",
                          "force_estimation_error_rms_slave", "rms_sync_error_deg",
                          "rms_resultant_force")}
    pooled["max_sync_error_deg"] = max(m["max_sync_error_deg"] for m in per_joint)
    pooled["stable"] = unstable is None and bool(all(m["stable"] for m in per_joint))
    pooled["left_1rad_at_s"] = unstable
    return {"run": asdict(r), "joints": n, "pooled": pooled, "per_joint": per_joint,
            "nm_per_unit": units.nm_per_unit.tolist(),
            "gravity_at_home": (units.to_units(_gravity_home(r, units))).tolist()}


def _pool(rms: list[float]) -> float:
    """The RMS over all joints from per-joint RMS values of equal length."""
    return math.sqrt(sum(v * v for v in rms) / len(rms))


def _gravity_home(r: ArmRun, units: Any) -> np.ndarray:
    from common.arm_model import gravity_nm
    return gravity_nm(load_arm(r.urdf, gravity=True), units.home_rad)


CASES = {
    "independent": dict(plant="independent"),
    "arm_no_gravity": dict(plant="arm", gravity=False),
    "arm_gravity_subtracted": dict(plant="arm", gravity=True, subtract="input"),
    "arm_full_model_subtracted": dict(plant="arm", gravity=True, subtract="input",
                                      inertial="last"),
    "arm_full_model_interval": dict(plant="arm", gravity=True, subtract="input",
                                    inertial="interval"),
    "arm_gravity_subtracted_after": dict(plant="arm", gravity=True, subtract="output"),
    "arm_gravity_not_subtracted": dict(plant="arm", gravity=True, subtract="none"),
}


def compare(**common: Any) -> dict[str, Any]:
    """Every case of `CASES` with the same settings, and the ratios to the independent joints."""
    out = {name: run_arm(ArmRun(**{**common, **kw})) for name, kw in CASES.items()}
    base = out["independent"]["pooled"]["force_estimation_error_rms"]
    # a run short enough to end before any force acts leaves the independent joints exact
    ratios = {name: res["pooled"]["force_estimation_error_rms"] / base if base > 0 else math.nan
              for name, res in out.items()}
    return {"cases": out, "force_estimation_rms_ratio": ratios}
