"""The simulator: the paper's comparison, the exchange semantics, batches equal single runs."""


import numpy as np
import pytest

from common.config import load_config
from sim.batch.experiment import batch_plant, run, run_batch
from sim.batch.metrics import metrics_from_traces
from sim.batch.actuator import joint_plant, joint_sensor
from sim.batch.models import measure_params, operator_params, plant_params, wall_params
from oracles.operator import operator_force
from oracles.plant import integrate
from oracles.wall import wall_force

pytestmark = pytest.mark.pure


def test_paper_comparison_properties(compare_results):
    m = {k: r.metrics for k, r in compare_results.items()}
    assert all(v["stable"] for v in m.values())
    dob = m["dob"]["max_sync_error_deg"]
    assert abs(dob - 0.0515) <= 0.1 * 0.0515
    for k in ("smado", "asmado"):
        assert m[k]["max_sync_error_deg"] <= 0.5 * dob
        assert m[k]["max_sync_error_deg"] <= 0.5 * m["asmo"]["max_sync_error_deg"]
    assert m["asmado"]["chattering"] <= 0.5 * m["smado"]["chattering"]


def test_metrics_from_traces_match_online_metrics(compare_results):
    r = compare_results["asmado"]
    tr = r.traces
    m = metrics_from_traces(tr["x_m"], tr["x_s"], tr["f_m"], tr["f_s"], tr["uf_m"], tr["uf_s"], 0.001)
    for k, v in r.metrics.items():
        assert m[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k


def test_table1_is_continuous_and_operator_switches_on_and_off():
    # the crate's operator (common/core/src/plant.rs): x_h of Table I, and its force (43)
    op = joint_plant(load_config(), "master")
    x_h = lambda t: op.force1(0.0, 0.0, t)[1]  # noqa: E731
    for t in (4.0, 8.0, 10.0, 14.0):
        assert x_h(t - 1e-9) == pytest.approx(x_h(t + 1e-9), abs=1e-6)
    assert x_h(4.0 + 1e-9) == pytest.approx(0.0, abs=1e-6)
    assert x_h(9.0) == pytest.approx(5.76, abs=1e-9)
    assert x_h(6.0) == pytest.approx(6.0 - 0.24 * 9.0, abs=1e-12)
    assert op.force1(1.0, 0.0, 3.0)[0] == 0.0 and op.force1(1.0, 0.0, 15.0)[0] == 0.0
    k_h = operator_params(load_config()).stiffness
    assert op.force1(0.0, 0.0, 6.0)[0] == pytest.approx(k_h * x_h(6.0))


def test_wall_only_pushes():
    # the crate's wall (common/core/src/plant.rs) at 3 deg, K_e = 200
    w = joint_plant(load_config(), "slave", lanes=3)
    f, _ = w.force(np.array([2.9, 3.1, 3.01]), np.array([5.0, 0.0, -100.0]), 0.0)
    # outside: nothing; inside at rest: the spring; leaving fast: no pull
    np.testing.assert_allclose(f, [0.0, -200 * 0.1, 0.0], rtol=1e-12)


def test_the_crates_plant_equals_the_reference_models():
    # the crate's (1) with RK4 against its oracle (tests/oracles/plant.py): the same equation
    # written twice, its terms summed in another order and 1/M a factor in the crate, a divisor
    # in the oracle, so within a few ulp of the terms (1e-12)
    cfg = load_config(overrides=["env.stiffness=2000"])
    pp, op, wp = plant_params(cfg), operator_params(cfg), wall_params(cfg)
    sp = batch_plant([cfg] * 3)        # the crate's: 3 masters, then their 3 slaves
    x = np.array([1.0, 2.5, 4.0, 2.99, 3.05, 3.2])
    v = np.array([0.5, -3.0, 10.0, 20.0, -1.0, 0.0])
    u = np.array([0.1, -0.2, 0.3, 1.0, -1.0, 0.0])
    for t in (1.0, 6.3):
        xn, vn = sp.step(x, v, u, t, 0.001)
        for i in range(6):
            f = (lambda a, b, tt: operator_force(op, a, b, tt)) if i < 3 else (lambda a, b, tt: wall_force(wp, a, b))
            xr, vr = integrate(pp, float(x[i]), float(v[i]), float(u[i]), f, t, 0.001, 2, "rk4")
            assert xn[i] == pytest.approx(xr, rel=1e-12, abs=1e-12)
            assert vn[i] == pytest.approx(vr, rel=1e-12, abs=1e-12)


def test_batch_with_mixed_parameters_equals_single_runs():
    keys = [["env.stiffness=20", "estimator.kind=dob"], ["env.stiffness=2000", "link.delay_ms=3"],
            ["plant.mass=0.003", "estimator.kind=smado", "link.loss=0.2"],
            ["link.jitter_ms=2", "estimator.kind=asmo"]]
    cfgs = [load_config(overrides=["sim.duration_s=7", *k]) for k in keys]
    batch = run_batch(cfgs)
    for c, b in zip(cfgs, batch):
        s = run(c)
        assert s.metrics == pytest.approx(b.metrics, rel=1e-9, abs=1e-12)


def test_zero_delay_uses_same_sample_and_delay_d_uses_d_samples_old():
    for d in (0, 1, 5):
        r = run(load_config(overrides=["sim.duration_s=1", f"link.delay_ms={d}"]), record=True)
        tr = r.traces
        n = np.arange(len(tr["t"]))
        ok = n >= d
        # what the master holds of the slave is the slave's measured state d samples ago
        np.testing.assert_array_equal(tr["rx1_m"][ok], tr["x1_s"][n[ok] - d])
        np.testing.assert_array_equal(tr["ruf_s"][ok], tr["uf_m"][n[ok] - d])
        assert np.allclose(tr["age_m"][ok], d * 0.001)


def test_a_lost_packet_leaves_the_previous_one_in_force():
    r = run(load_config(overrides=["sim.duration_s=2", "link.loss=0.3", "link.delay_ms=2"]), record=True)
    age = r.traces["age_s"][20:]   # before the first packet arrives there is nothing to hold
    # ages grow by one sample while packets are lost, and never fall below the delay
    assert age.min() >= 0.002 - 1e-12 and age.max() > 0.004
    steps = np.round(np.diff(age) / 0.001)
    assert set(np.unique(steps)) <= set(range(-50, 2))
    assert r.link["m2s_loss"] == pytest.approx(0.3, abs=0.03)


def test_measurement_quantises_and_filters():
    cfg = load_config(overrides=["measurement.mode=realistic"])
    res = 360.0 / 16384
    sensor = joint_sensor(cfg)            # the crate's (common/core/src/plant.rs)
    vs = []
    for n in range(400):
        x = 10.0 * n * 0.001          # 10 deg/s: a count every ~2 samples
        q, v = sensor.measure(x, 10.0, 0.001)
        vs.append(v)
        assert abs(q - x) <= res / 2 + 1e-12
        assert round(q / res) * res == pytest.approx(q)
    assert np.mean(vs[200:]) == pytest.approx(10.0, rel=0.05)
    assert np.std(vs[200:]) > 1.0       # quantisation noise is really there


def test_unstable_run_is_reported_not_raised():
    # forward Euler of the DOB is unstable for ς dt > 2
    r = run(load_config(overrides=["sim.duration_s=8", "estimator.kind=dob", "estimator.dob_gain=2500",
                                   "bilateral.u_max=1e6"]))
    assert r.metrics["stable"] is False


def test_realistic_measurement_stays_stable():
    cfgs = [load_config(overrides=["measurement.mode=realistic", f"estimator.kind={k}", "sim.duration_s=12"])
            for k in ("dob", "asmado")]
    for r in run_batch(cfgs):
        assert r.metrics["stable"]
        assert r.metrics["max_sync_error_deg"] < 0.5
