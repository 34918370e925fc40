"""The coupled URDF arm: model, units, modelled load, plant, and a short two-sided run."""

from __future__ import annotations

import numpy as np
import pytest

from common.arm_model import DEG_PER_RAD, gravity_nm, inertia_matched_units, load_arm, mass_matrix
from common.control.load import LoadParams, modelled_load
from common.errors import ConfigError
from sim.batch.coupled_arm import ARM7_URDF, ArmState, arm_accel, arm_step, coupled_arm
from sim.batch.arm_experiment import ARM7_HOME_DEG, ArmRun, run_arm

pytestmark = pytest.mark.pure

M_N = 0.0025


@pytest.fixture(scope="module")
def arm():
    return load_arm(ARM7_URDF)


@pytest.fixture(scope="module")
def units(arm):
    return inertia_matched_units(arm, ARM7_HOME_DEG, M_N)


def test_arm7_is_openarm_like(arm):
    m = arm.model
    assert arm.n == 7
    moving = sum(m.inertias[i].mass for i in range(1, 8))
    assert 4.0 < moving < 5.0                  # OpenArm v10's links 1-7 (no gripper)
    # hanging at q = 0: gravity holds the arm there, so small torques; at home the shoulder and
    # elbow carry the arm
    g0 = gravity_nm(arm, np.zeros(7))
    gh = gravity_nm(arm, np.radians(ARM7_HOME_DEG))
    assert np.max(np.abs(g0)) < 0.2
    assert abs(gh[0]) > 2.0 and abs(gh[3]) > 2.0
    assert np.all(np.abs(gh) < arm.effort_nm)


def test_gravity_off_is_off():
    assert np.allclose(gravity_nm(load_arm(ARM7_URDF, gravity=False), np.radians(ARM7_HOME_DEG)), 0)


def test_inertia_matched_units(arm, units):
    """A unit command on one joint, every other joint free and gravity off, accelerates it at
    1 / M_n deg/s² at home: each joint reads as the nominal joint."""
    p = coupled_arm(load_arm(ARM7_URDF, gravity=False), units, damping=0.0)
    z = np.zeros(7)
    for j in range(7):
        a = arm_accel(p, z, z, np.eye(7)[j])
        assert a[j] == pytest.approx(1.0 / M_N, rel=1e-9)
    # and N·m ↔ units, deg ↔ rad round-trip
    assert np.allclose(units.to_units(units.to_nm([1.0] * 7)), 1.0)
    assert np.allclose(units.x_deg(units.q_rad([3.0] * 7)), 3.0)
    assert np.allclose(units.q_rad(0.0), np.radians(ARM7_HOME_DEG))
    M = mass_matrix(arm, units.home_rad)
    assert np.all(units.nm_per_unit * M_N * DEG_PER_RAD <= np.diag(M) + 1e-12)


def test_home_outside_limits_names_joint(arm):
    with pytest.raises(ConfigError, match=r"home_deg\[3\] = -10.*joint4"):
        inertia_matched_units(arm, (0, 0, 0, -10, 0, 0, 0), M_N)


def test_modelled_load_holds_the_arm(arm, units):
    """Commanding the modelled load holds the arm at rest; commanding nothing lets it fall."""
    p = coupled_arm(arm, units, damping=0.04)
    lp = LoadParams(load_arm(ARM7_URDF), units)
    held = fell = ArmState(np.zeros(7), np.zeros(7))
    for k in range(200):
        held = arm_step(p, held, modelled_load(lp, held.x_deg, held.v_dps), k * 1e-3, 1e-3)
        fell = arm_step(p, fell, np.zeros(7), k * 1e-3, 1e-3)
    assert np.max(np.abs(held.x_deg)) < 1e-6
    assert np.max(np.abs(fell.x_deg)) > 5.0


def test_modelled_load_with_acceleration_closes_each_joint(units):
    """Given the true acceleration, the modelled load is everything of the arm that a joint's
    nominal model M_n ẍ + B ẋ = u + T_f leaves out: the identity holds joint by joint."""
    arm = load_arm(ARM7_URDF)
    p = coupled_arm(arm, units, damping=0.04)
    lp = LoadParams(load_arm(ARM7_URDF), units, mass_n=M_N)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, v = rng.uniform(-10, 10, 7), rng.uniform(-50, 50, 7)
        u, f = rng.uniform(-5, 5, 7), rng.uniform(-2, 2, 7)
        a = arm_accel(p, x, v, u + f - 0.04 * v)
        assert np.allclose(M_N * a + 0.04 * v, u + f - modelled_load(lp, x, v, a), atol=1e-9)


def test_modelled_load_friction_terms(arm, units):
    lp = LoadParams(arm, units)
    lf = LoadParams(arm, units, coulomb=0.5, coulomb_band_dps=2.0, viscous=0.1)
    q, qd = np.zeros(7), np.array([-10.0, -1.0, 0.0, 1.0, 10.0, 0.0, 0.0])
    d = modelled_load(lf, q, qd) - modelled_load(lp, q, qd)
    assert np.allclose(d, 0.5 * np.clip(qd / 2.0, -1, 1) + 0.1 * qd)


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_the_crates_arm_step_is_its_oracles(arm, units, method):
    """The crate's arm step (`plant::arm_step`: each joint's k u + T_ext − B ẋ, the stages'
    times, the sub-steps) against the oracle's integrator (tests/oracles/plant.py) over the
    same rigid body (Pinocchio's ABA), the master's joints pushed by the operator (Table I,
    each scaled and delayed), the slave's by their walls, from states in and out of contact.
    Two writings of one integrator whose sums differ in order, the rigid body's terms up to
    ~1e4 times the state's change: within 1e-10 of the state; a wrong force, sign or stage time
    is off by far more."""
    from oracles.operator import operator_force
    from oracles.plant import integrate
    from oracles.wall import wall_force
    from sim.batch.models import OperatorParams, WallParams

    scale, phase = np.linspace(1.0, 0.7, 7), np.linspace(0.0, 0.5, 7)
    op = OperatorParams("table1", 1.0, 0.5, 0.0, 0.0, 0.0, scale=scale, phase_s=phase)
    wp = WallParams(3.0, 200.0, 0.05)
    b, k = np.linspace(0.03, 0.05, 7), np.linspace(0.9, 1.1, 7)
    pm = coupled_arm(arm, units, b, k, 3, method, operator=op)
    ps = coupled_arm(arm, units, b, k, 3, method, wall=wp)

    def f_op(x, v, t):                 # the oracle's operator, joint by joint
        ops = [OperatorParams("table1", 1.0, 0.5, 0.0, 0.0, 0.0, scale=s, phase_s=p)
               for s, p in zip(scale, phase)]
        return np.array([operator_force(o, float(a), float(c), t) for o, a, c in zip(ops, x, v)])

    def accel(p, x, v, u, f):
        return arm_accel(p, x, v, k * u + f - b * v)

    rng = np.random.default_rng(5)
    for t0 in (4.3, 6.1, 9.05):
        x, v = rng.uniform(-1.0, 5.0, 7), rng.uniform(-30.0, 30.0, 7)
        u = rng.uniform(-2.0, 2.0, 7)
        for p, force in ((pm, f_op), (ps, lambda x, v, t: wall_force(wp, x, v))):
            got = arm_step(p, ArmState(x, v), u, t0, 1e-3)
            want = integrate(p, x, v, u, force, t0, 1e-3, 3, method, accel)
            np.testing.assert_allclose(got.x_deg, want[0], rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(got.v_dps, want[1], rtol=1e-10, atol=1e-10)
    assert np.any(x > 3.0)             # some joint was inside its wall


def test_two_sided_arm_gravity_subtracted():
    """Three simulated seconds (free motion, then the walls): with gravity on and the modelled
    load subtracted at the estimators' input the force estimates are as good as on the same
    arm without gravity; subtracted after the estimate it is worse (the estimator lags the
    load); not subtracted, the force channel carries the weight and the arms fall."""
    kw = dict(estimator="dob", duration_s=3.0, table_start_s=4.0)
    indep = run_arm(ArmRun(plant="independent", **kw))["pooled"]
    flat = run_arm(ArmRun(plant="arm", gravity=False, **kw))["pooled"]
    sub = run_arm(ArmRun(plant="arm", gravity=True, subtract="input", **kw))["pooled"]
    after = run_arm(ArmRun(plant="arm", gravity=True, subtract="output", **kw))["pooled"]
    raw = run_arm(ArmRun(plant="arm", gravity=True, subtract="none", **kw))["pooled"]
    assert indep["stable"] and flat["stable"] and sub["stable"] and after["stable"]
    fe = "force_estimation_error_rms"
    assert sub[fe] <= 1.05 * flat[fe]
    assert after[fe] > sub[fe]
    assert sub[fe] > indep[fe]                # what is left is the arm's inertial coupling ...
    assert not raw["stable"]
    full = run_arm(ArmRun(plant="arm", gravity=True, subtract="input", inertial="last", **kw))
    assert full["pooled"]["stable"]
    assert full["pooled"][fe] < sub[fe]       # ... which the full model takes out
    assert full["pooled"][fe] <= 2.0 * indep[fe]


def test_asmado_on_the_arm_with_its_dynamics():
    """ASMADO's fast assist on the coupled arm: with the arm's dynamics taken out at its input
    over the interval the acceleration belongs to, it is stable and within 2× of independent
    joints (docs/coupled-arm.md)."""
    kw = dict(estimator="asmado", duration_s=3.0, table_start_s=4.0)
    indep = run_arm(ArmRun(plant="independent", **kw))["pooled"]
    full = run_arm(ArmRun(plant="arm", gravity=True, subtract="input", inertial="interval", **kw))
    assert full["pooled"]["stable"]
    fe = "force_estimation_error_rms"
    assert full["pooled"][fe] <= 2.0 * indep[fe]


def _arm_configs(models, **over):
    """The reference arm of seven joints, Table I from its 4 s (the approach to the walls), as
    independent joints and, per `arm.load_model` in `models`, on the coupled URDF arm."""
    from common.config import load_config
    from sim.batch.arm import _toml_inline, reference_joints
    from sim.batch.coupled_arm import ARM7_URDF

    js = reference_joints(7)
    for j in js:
        j["operator"]["phase_s"] -= 4.0
    ov = ["joints=7", f"joint={_toml_inline(js)}", "sim.duration_s=3",
          *(f"{k}={v}" for k, v in over.items())]
    return [load_config(None, ov)] + [
        load_config(None, ov + [f"arm.urdf={ARM7_URDF}", f"arm.load_model={m}"]) for m in models]


def _pooled(res, key="force_estimation_error_rms"):
    return float(np.sqrt(np.mean([m[key] ** 2 for m in res.joints])))


def test_batch_simulator_runs_the_coupled_arm_with_gravity():
    """Issue 15: with the coupled URDF arm and gravity on, the config's sides (the project's
    side step, subtracting the modelled load at the estimators' input) keep the master's force
    channel on the slave's contact: force-estimation RMS (both sides pooled, and the slave's
    estimate the master receives) within 2× the independent joints. With no model the force
    channel carries the weight and the arms fall."""
    from sim.batch.experiment import run_batch

    indep, dyn, none = run_batch(_arm_configs(["dynamics", "none"], **{"estimator.kind": "asmado"}))
    assert len(dyn.joints) == 7
    assert all(m["stable"] for m in indep.joints) and all(m["stable"] for m in dyn.joints)
    assert _pooled(dyn) <= 2.0 * _pooled(indep)
    # the master's force channel is the slave's estimate of its contact
    assert _pooled(dyn, "force_estimation_error_rms_slave") <= 2.0 * _pooled(
        indep, "force_estimation_error_rms_slave")
    assert not all(m["stable"] for m in none.joints)


def test_coupled_arm_side_params_and_refusals():
    """The arm's keys reach the side step: the modelled load, the motors' effort limits as
    saturation, the interval form for `dynamics`; a URDF whose joints are not the side's, or a
    link the coupled simulation does not model, is refused naming the key."""
    from common.config import load_config
    from common.control.arm import stepper
    from common.control.side import side_params
    from common.errors import ConfigError
    from master_side.role import MASTER
    from sim.batch.coupled_arm import ARM7_URDF, run_coupled

    _, dyn, grav = _arm_configs(["dynamics", "gravity"])
    p = side_params(dyn, MASTER)
    assert p.load is not None and p.load_inertial == "interval"
    assert np.allclose(p.u_max, p.load.units.to_units(p.load.arm.effort_nm))
    assert side_params(grav, MASTER).load_inertial == "none"
    assert stepper(dyn, MASTER).kind == "numpy"
    with pytest.raises(ConfigError, match="arm.urdf"):
        side_params(load_config(None, ["joints=3", f"arm.urdf={ARM7_URDF}"]), MASTER)
    with pytest.raises(ConfigError, match="link.m2s.delay_ms"):
        run_coupled(load_config(None, ["joints=7", f"arm.urdf={ARM7_URDF}", "link.m2s.delay_ms=5"]))
