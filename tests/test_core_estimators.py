"""The compiled estimators (common/core) against the Python ones they replaced (tests/estimator_oracle.py).

One step: each estimator, on one joint's floats and on arrays of 1 and of 5 joints (parameters
per joint), from the same state and measurements, gives outputs and next states within a few
ulps. The crate evaluates every expression in the Python's order, so the arithmetic is the same
IEEE operations; what may differ is pow (sig^α of (6) and (8)), from the platform's libm or
numpy's SIMD kernels, by an ulp, and an ulp of a term in a sum is an ulp of the sum's largest
term: the bound is 4 ulps of the largest magnitude in the compared vector.

Whole runs: the same one-ulp seeds grow over thousands of steps through the sliding-mode
switches, as they do between numpy's AVX2 and AVX-512 kernels (tests/test_compare_record.py:
about 1e-12 of a metric over 20 000 steps); 1e-9 relative is far below what any change of an
equation moves.
"""

import math

import numpy as np
import pytest

import estimator_oracle as oracle
from common.config import ESTIMATOR_KINDS, load_config, with_overrides
from common.control import estimators as est
from common.control.estimators import EstimatorSpec, estimator_params, make_estimator
from sim.batch.models import PlantParams, integrate

pytestmark = pytest.mark.pure

DT = 0.001
BASE = estimator_params(load_config())
VARIANTS = {
    "paper": BASE,
    "layers": est.EstimatorParams(**{**{f: getattr(BASE, f) for f in est._FIELDS},
                                     "boundary_layer": 0.05, "sigma_dead_zone": 0.02,
                                     "chi_boundary_layer": 2.0, "coulomb": 0.03,
                                     "coulomb_band": 1.5}),
    "alpha": est.EstimatorParams(**{**{f: getattr(BASE, f) for f in est._FIELDS},
                                    "alpha1": 1.3, "alpha2": 0.3}),
}


def ulps_apart(a, b) -> float:
    """Largest difference of two vectors in ulps of the largest magnitude among them."""
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    scale = np.spacing(max(np.max(np.abs(a)), np.max(np.abs(b)), 1e-300))
    return float(np.max(np.abs(a - b)) / scale)


def random_state(kind, rng, shape):
    """A state as the estimator can hold it, away from its start (every switch on either side)."""
    draw = lambda lo, hi: rng.uniform(lo, hi, shape) if shape else float(rng.uniform(lo, hi))  # noqa: E731
    init = oracle.ORACLE[kind][0]
    n = len(init(BASE, 0.0, 0.0))
    vals = [draw(-2.0, 2.0) for _ in range(n)]
    if kind == "asmado":
        vals[5] = draw(0.0005, 0.6)          # φ̂ both sides of its floor and its clamp
        vals[2] = draw(0.0, 1.0)             # ψ̂ ≥ 0
    if kind == "asmo":
        vals[1] = draw(0.0, 1.0)             # L̂ ≥ 0
    return type(init(BASE, 0.0, 0.0))(*vals)


def params_of_joints(p, n, rng):
    """`p` with mass, Γ and the sliding slope different on each of n joints."""
    kw = {f: getattr(p, f) for f in est._FIELDS}
    kw["mass"] = p.mass * rng.uniform(0.8, 1.2, n)
    kw["gamma"] = p.gamma * rng.uniform(0.8, 1.2, n)
    kw["slope"] = p.slope * rng.uniform(0.5, 2.0, n)
    return est.EstimatorParams(**kw)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("kind", ESTIMATOR_KINDS)
@pytest.mark.parametrize("joints", [0, 1, 5])           # 0: one joint's floats
def test_one_step_is_the_python_one_within_a_few_ulps(kind, variant, joints):
    rng = np.random.default_rng([joints, len(variant), ESTIMATOR_KINDS.index(kind)])
    spec, (_, o_out, o_upd) = make_estimator(kind), oracle.ORACLE[kind]
    p = VARIANTS[variant]
    if joints > 1:
        p = params_of_joints(p, joints, rng)
    shape = (joints,) if joints else ()
    worst = 0.0
    for _ in range(200):
        s = random_state(kind, rng, shape)
        x1, x2, u = (rng.uniform(-3.0, 3.0, shape) if joints else float(rng.uniform(-3.0, 3.0))
                     for _ in range(3))
        o, o_ref = spec.output(p, type(s)(*s), x1, x2), o_out(p, s, x1, x2)
        assert type(o) is est.EstimatorOutput
        worst = max(worst, ulps_apart(o, o_ref))
        new, new_ref = spec.update(p, s, o, x1, x2, u, DT), o_upd(p, s, o_ref, x1, x2, u, DT)
        assert type(new).__name__ == type(new_ref).__name__ and new._fields == new_ref._fields
        if not joints:
            assert all(type(v) is float for v in (*o, *new))
        else:
            assert all(np.shape(v) == shape for v in (*o, *new))
        worst = max(worst, ulps_apart(new, new_ref))
    assert worst <= 4.0, worst


@pytest.mark.parametrize("kind", ESTIMATOR_KINDS)
def test_init_is_the_python_one(kind):
    rng = np.random.default_rng(7)
    x1, x2 = rng.uniform(-3, 3, 4), rng.uniform(-3, 3, 4)
    p = params_of_joints(VARIANTS["layers"], 4, rng)
    got, want = make_estimator(kind).init(p, x1, x2), oracle.ORACLE[kind][0](p, x1, x2)
    assert ulps_apart(got, [np.broadcast_to(v, (4,)) for v in want]) <= 4.0
    one = make_estimator(kind).init(BASE, 0.3, -1.0)
    assert ulps_apart(one, oracle.ORACLE[kind][0](BASE, 0.3, -1.0)) <= 4.0


def _open_loop(spec_fns, p, steps=3000):
    """One joint's estimator on floats beside a plant that meets a stiff wall, driven by a
    command that swings it into the wall and back: every switch of the estimator is hit."""
    init, output, update = spec_fns
    plant = PlantParams(p.mass * 1.1, p.damping * 0.9, 1.0, 0.01)
    wall = lambda x, v, t: -(200.0 * (x - 0.5) + 0.05 * v) if x > 0.5 else 0.0  # noqa: E731
    x = v = 0.0
    s = init(p, x, v)
    out = []
    for n in range(steps):
        o = output(p, s, x, v)
        u = 0.3 * math.sin(2 * math.pi * 2.0 * n * DT) - 0.5 * o.u_f
        out.append(o.u_f)
        s = update(p, s, o, x, v, u, DT)
        x, v = integrate(plant, x, v, u, wall, n * DT, DT, 4, "rk4")
    return np.array(out)


@pytest.mark.parametrize("kind", ESTIMATOR_KINDS)
def test_a_whole_float_run_is_the_python_one(kind):
    spec = make_estimator(kind)
    for p in (VARIANTS["paper"], VARIANTS["layers"]):
        got = _open_loop((spec.init, spec.output, spec.update), p)
        want = _open_loop(oracle.ORACLE[kind], p)
        assert np.max(np.abs(want)) > 0.05                   # it pushed on the wall
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.max(np.abs(want)))


def test_a_whole_batch_run_is_the_python_one(monkeypatch):
    """The simulator's batch (numpy arrays over runs, both sides stacked) with the compiled
    estimators and with the oracle's: the four estimators in one batch (each on its runs'
    indices), on the realistic sensor preset (its dead zone and boundary layers switch)."""
    from sim.batch import experiment

    cfgs = [with_overrides(load_config(), [f"estimator.kind={k}", "measurement.mode=realistic",
                                           "sim.duration_s=7"])
            for k in ESTIMATOR_KINDS]
    got = experiment.run_batch(cfgs, record=True)
    oracle_specs = {k: EstimatorSpec(k, *fns) for k, fns in oracle.ORACLE.items()}
    monkeypatch.setattr(experiment, "make_estimator", lambda k: oracle_specs[k])
    want = experiment.run_batch(cfgs, record=True)
    for g, w in zip(got, want):
        assert np.max(np.abs(w.traces["f_s"])) > 0.1         # the slave reached the wall
        for name in ("max_sync_error_deg", "rms_sync_error_deg", "max_resultant_force"):
            assert math.isclose(g.metrics[name], w.metrics[name], rel_tol=1e-9), name
        for sig in ("uf_m", "uf_s", "x_m", "x_s"):
            a, b = g.traces[sig], w.traces[sig]
            assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(b)), sig
