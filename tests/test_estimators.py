"""Each estimator alone on a plant with a known external force; float and numpy paths agree."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from common.config import ESTIMATOR_KINDS, load_config
from common.control.estimators import estimator_params, make_estimator
from common.control.law import half, law_params, saturate
from sim.batch.models import PlantParams, integrate

pytestmark = pytest.mark.pure

DT = 0.001
P = estimator_params(load_config())
PLANT = PlantParams(P.mass, P.damping, P.force_coeff, 0.0)


def open_loop(kind, force, command, duration, p=P, plant=PLANT):
    """Run one estimator on a plant driven by `command(t)` and pushed by `force(t)`."""
    spec = make_estimator(kind)
    x = v = 0.0
    s = spec.init(p, x, v)
    t_, f_, uf_, phi_ = [], [], [], []
    for n in range(int(round(duration / DT))):
        t = n * DT
        o = spec.output(p, s, x, v)
        u = command(t)
        t_.append(t); f_.append(force(t)); uf_.append(o.u_f); phi_.append(o.phi_hat)
        s = spec.update(p, s, o, x, v, u, DT)
        x, v = integrate(plant, x, v, u, lambda xx, vv, tt: force(tt), t, DT, 4, "rk4")
    return np.array(t_), np.array(f_), np.array(uf_), np.array(phi_)


def cmd(t):
    return 0.2 * math.sin(2 * math.pi * 1.5 * t)


def test_dob_step_is_first_order_with_bandwidth_dob_gain():
    t0, F = 0.1, 1.0
    t, f, uf, _ = open_loop("dob", lambda t: F if t >= t0 else 0.0, lambda t: 0.0, 0.3)
    after = t >= t0
    tau = 1.0 / P.dob_gain
    expected = F * (1.0 - np.exp(-(t[after] - t0) / tau))
    # one sample of lag from forward Euler on sampled data, nothing more
    assert np.max(np.abs(uf[after] - expected)) < 0.12 * F
    t63 = t[after][np.argmax(uf[after] >= 0.632 * F)] - t0
    assert abs(t63 - tau) <= 2 * DT
    assert abs(uf[-1] - F) < 1e-3
    assert np.all(np.abs(uf[t < t0]) < 1e-9)


@pytest.mark.parametrize("name, force", [
    ("step", lambda t: 1.5 if t >= 0.2 else 0.0),
    ("ramp", lambda t: 3.0 * max(0.0, t - 0.2)),
    ("sine", lambda t: 1.0 * math.sin(2 * math.pi * 2.0 * t)),
])
def test_asmado_error_settles_in_a_small_bound_and_beats_dob(name, force):
    t, f, uf, phi = open_loop("asmado", force, cmd, 1.2)
    _, _, uf_dob, _ = open_loop("dob", force, cmd, 1.2)
    settled = t >= 0.4
    err = np.abs(uf[settled] - f[settled])
    err_dob = np.abs(uf_dob[settled] - f[settled])
    assert err.max() < 0.03, (name, err.max())
    if name != "step":           # a step settles for both; ASMADO wins on moving forces
        assert err.max() < 0.5 * err_dob.max(), (name, err.max(), err_dob.max())


@pytest.mark.parametrize("kind", ESTIMATOR_KINDS)
def test_every_estimator_tracks_a_constant_force(kind):
    t, f, uf, _ = open_loop(kind, lambda t: 1.0 if t >= 0.1 else 0.0, cmd, 1.0)
    assert abs(np.mean(uf[t > 0.8]) - 1.0) < 0.05


def test_phi_hat_stays_in_its_band_under_impacts():
    rng = np.random.default_rng(3)
    jumps = rng.uniform(-4, 4, 40)
    force = lambda t: jumps[min(int(t / 0.05), 39)]  # noqa: E731
    _, _, _, phi = open_loop("asmado", force, lambda t: 2.0 * math.sin(40 * t), 2.0)
    assert phi.min() >= P.adapt_floor - 1e-15
    assert phi.max() <= P.phi_max + 1e-15
    assert phi.max() > 2 * P.adapt_floor     # the law did adapt upward somewhere


def test_phi_hat_clamp_is_the_configured_one():
    p = estimator_params(load_config(overrides=["estimator.phi_max=0.02"]))
    _, _, _, phi = open_loop("asmado", lambda t: 3.0 * (int(t / 0.05) % 2), lambda t: 0.0, 1.0, p=p)
    assert phi.max() <= 0.02 + 1e-15 and phi.max() > 0.019


def _closed_loop_sequence(kind, xs, vs, us):
    spec = make_estimator(kind)
    s = spec.init(P, xs[0], vs[0])
    outs = []
    for x, v, u in zip(xs, vs, us):
        o = spec.output(P, s, x, v)
        outs.append(o)
        s = spec.update(P, s, o, x, v, u, DT)
    return outs, s


@pytest.mark.parametrize("kind", ESTIMATOR_KINDS)
def test_float_and_numpy_paths_give_the_same_numbers(kind):
    rng = np.random.default_rng(7)
    n, joints = 400, 6
    xs = np.cumsum(rng.normal(0, 0.01, (n, joints)), axis=0)
    vs = rng.normal(0, 2.0, (n, joints))
    us = rng.normal(0, 1.0, (n, joints))
    arr_outs, arr_state = _closed_loop_sequence(kind, xs, vs, us)
    for j in range(joints):
        f_outs, f_state = _closed_loop_sequence(kind, [float(a) for a in xs[:, j]],
                                                [float(a) for a in vs[:, j]], [float(a) for a in us[:, j]])
        for a, b in zip(arr_outs, f_outs):
            assert type(b.u_f) is float
            np.testing.assert_allclose([getattr(a, k)[j] for k in a._fields], list(b), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose([getattr(arr_state, k)[j] for k in arr_state._fields], list(f_state),
                                   rtol=1e-12, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(x=st.floats(-50, 50), v=st.floats(-500, 500), u=st.floats(-20, 20))
def test_output_depends_on_state_and_measurement_only(x, v, u):
    spec = make_estimator("asmado")
    s = spec.init(P, 0.0, 0.0)
    o1 = spec.output(P, s, x, v)
    o2 = spec.output(P, s, x, v)
    assert o1 == o2
    s2 = spec.update(P, s, o1, x, v, u, DT)
    assert all(math.isfinite(a) for a in s2)


def test_law_with_perfect_estimates_gives_error_dynamics_17():
    """M_n ë + (B_n + 2 k_d) ė + 2 k_p e = 0 when u_f = T_f exactly (here T_f = 0)."""
    cfg = load_config()
    lp = law_params(cfg)
    xm, vm, xs, vs = 1.0, 0.0, 0.0, 0.0
    es = []
    for n in range(600):
        es.append(xm - xs)
        um = saturate(half("master", lp, xm, vm, xs, vs, 0.0), lp.u_max)    # the crate's halves
        us = saturate(half("slave", lp, xs, vs, xm, vm, 0.0), lp.u_max)
        zero = lambda x, v, t: 0.0  # noqa: E731
        xm, vm = integrate(PLANT, xm, vm, um, zero, n * DT, DT, 8, "rk4")
        xs, vs = integrate(PLANT, xs, vs, us, zero, n * DT, DT, 8, "rk4")
    t = np.arange(600) * DT
    M, c, k = P.mass, P.damping + 2 * lp.kd, 2 * lp.kp
    wn, zeta = math.sqrt(k / M), c / (2 * math.sqrt(k * M))
    wd = wn * math.sqrt(1 - zeta ** 2)
    e_exact = np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))
    assert np.max(np.abs(np.array(es) - e_exact)) < 0.06   # ZOH at 1 ms of a 6 Hz mode
    # and the PD terms do not cancel: the error is really driven to zero
    assert abs(es[-1]) < 0.02


def test_saturation_is_fed_back_to_the_estimator():
    """A saturated command must not look like an external force."""
    p = estimator_params(load_config())
    spec = make_estimator("asmado")
    x = v = 0.0
    s = spec.init(p, x, v)
    u_max = 0.5
    for n in range(600):
        o = spec.output(p, s, x, v)
        u = saturate(5.0, u_max)           # the law asked for 5, the drive got 0.5
        s = spec.update(p, s, o, x, v, u, DT)
        x, v = integrate(PLANT, x, v, u, lambda a, b, c: 0.0, n * DT, DT, 4, "rk4")
    assert abs(o.u_f) < 0.02
