"""The delay-robust coupling modes: exactness at zero delay, TDPA's passivity under delay, jitter
and loss, the wave transform's passivity, stability where the paper's law (16) fails. The runs
are the crate's (the batch simulator); the per-sample properties are shown on the oracle of the
modes (tests/oracles/delay_modes.py, roles.py), which tests/test_core_side.py holds the crate's
modes to within 4 ulps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.packet import Packet
from common.control.coupling import MODES, coupling_params, make_mode
from common.config import DELAY_MODES, load_config
from common.errors import ConfigError
from oracles import delay_modes as oracle_modes
from oracles.delay_modes import (History, ring_put, history_init, history_lookup,
                                 measured_one_way_samples, smoothed_delay,
                                 tdpa_passivity_controller)
from oracles.roles import SLAVE, wave_master_port, wave_slave_port
from sim.batch.experiment import run, run_batch

pytestmark = pytest.mark.pure

SHORT = ["sim.duration_s=12"]
METRICS = ("max_sync_error_deg", "rms_sync_error_deg", "chattering", "force_estimation_error_rms",
           "max_resultant_force")


def cfg(*over):
    return load_config(None, [*SHORT, *over])


def test_every_declared_mode_is_built_and_unknown_names_are_refused():
    assert set(MODES) == set(DELAY_MODES)
    with pytest.raises(ConfigError, match="not one of"):
        make_mode("smith")


@pytest.mark.timeout(120)
def test_zero_delay_tdpa_and_filtered_tdpa_equal_plain_and_never_dissipate():
    modes = ("plain", "tdpa", "filtered_tdpa", "matched", "predict")
    res = run_batch([cfg(f'bilateral.delay_mode="{m}"', "env.stiffness=2000") for m in modes],
                    record=True)
    ref = res[0]
    # at zero delay each mode reduces to (16), through its own expressions: a whole run agrees
    # to rounding (1e-9 of each metric, 1e-9 of the command's scale), not bit for bit, since the
    # expressions reach numpy's CPU-chosen kernels differently; a mode that did not reduce to
    # (16) would differ at the contact by percent
    for r in res[1:]:
        for k in METRICS:
            a, b = r.metrics[k], ref.metrics[k]
            if isinstance(b, float):
                assert a == pytest.approx(b, rel=1e-9, abs=1e-12), (r.config.bilateral.delay_mode, k)
            else:
                assert a == b, (r.config.bilateral.delay_mode, k)
        scale = float(np.max(np.abs(ref.traces["u_s"])))
        np.testing.assert_allclose(r.traces["u_s"], ref.traces["u_s"], rtol=1e-9, atol=1e-9 * scale)
    for r in res[1:4]:
        assert np.all(r.traces["dissipated_m"] == 0.0) and np.all(r.traces["dissipated_s"] == 0.0)
        assert r.traces["energy_out_s"][-1] > 0.0      # the observer did run


def assert_tdpa_energy_bound(tr, side):
    """The TDPA observer is one sample behind, so the net output (E_out − D) may exceed the newest
    received input by at most one sample's requested output, never more, and never drifts; the
    dissipated energy only grows. Returns the series for further checks."""
    e_in, e_out, diss = tr[f"energy_in_{side}"], tr[f"energy_out_{side}"], tr[f"dissipated_{side}"]
    step_out = np.diff(np.concatenate([[0.0], e_out]))
    excess = (e_out - diss) - e_in
    assert np.all(excess <= np.maximum.accumulate(step_out) + 1e-12), side
    assert np.all(np.diff(diss) >= 0.0), side
    return e_in, e_out, diss, step_out, excess


@pytest.mark.timeout(120)
@pytest.mark.parametrize("link", [
    ["link.delay_ms=10"],
    ["link.delay_ms=5", "link.jitter_ms=8", "link.loss=0.2", 'link.loss_model="gilbert_elliott"'],
])
def test_tdpa_port_is_passive_under_delay_jitter_and_loss(link):
    r = run(cfg('bilateral.delay_mode="tdpa"', "env.stiffness=2000", *link), record=True)
    tr = r.traces
    for side in "ms":
        e_in, e_out, diss, step_out, excess = assert_tdpa_energy_bound(tr, side)
        assert excess[-1] <= step_out.max() + 1e-12
        assert np.all(np.diff(e_in) >= 0.0)
        assert np.all(np.diff(e_out) >= 0.0)
        # without the controller the delayed channel would at times have put out more than came
        # in, by many samples' worth: the controller had work to do
        assert np.max(e_out - e_in) > 3.0 * step_out.max() and diss[-1] > 0.0, side


@settings(max_examples=200, deadline=None)
@given(f=st.floats(-50, 50), v=st.floats(-50, 50), e_in=st.floats(0, 10), e_out=st.floats(0, 10),
       diss=st.floats(0, 10))
def test_passivity_controller_never_reverses_the_force_and_dissipates_what_it_says(f, v, e_in,
                                                                                  e_out, diss):
    dt = 1e-3
    f2, e_out2, diss2, d = tdpa_passivity_controller(f, v, e_in, e_out, diss, dt)
    assert d >= 0.0 and diss2 == diss + d
    assert abs(f2) <= abs(f) and f2 * f >= 0.0
    p_req = max(f * v, 0.0) * dt
    assert d <= p_req + 1e-15
    assert math.isclose(max(f2 * v, 0.0) * dt, p_req - d, rel_tol=1e-9, abs_tol=1e-12)
    if e_out - diss > e_in:       # a deficit is taken out of this sample's output, up to all of it
        assert math.isclose(d, min(e_out - diss - e_in, p_req), rel_tol=1e-9, abs_tol=1e-15)


def test_passivity_controller_is_the_same_on_floats_and_arrays():
    args = (np.array([1.0, -2.0, 3.0]), np.array([0.5, -1.0, 0.0]), np.array([0.0, 1e-3, 0.0]),
            np.array([2e-3, 3e-3, 1.0]), np.array([0.0, 0.0, 0.0]))
    out_a = tdpa_passivity_controller(*args, 1e-3)
    for i in range(3):
        out_f = tdpa_passivity_controller(*(float(a[i]) for a in args), 1e-3)
        for a, b in zip(out_a, out_f):
            assert type(b) is float and a[i] == pytest.approx(b)


@settings(max_examples=200, deadline=None)
@given(b=st.floats(0.01, 10), x2=st.floats(-100, 100), v_in=st.floats(-100, 100),
       tau=st.floats(-100, 100), u_in=st.floats(-100, 100))
def test_wave_transform_is_passive_per_sample(b, x2, v_in, tau, u_in):
    # master end: power into the channel equals (u_out² − v_in²)/2
    tau_m, u_out = wave_master_port(b, x2, v_in)
    assert math.isclose(x2 * tau_m, 0.5 * (u_out ** 2 - v_in ** 2), rel_tol=1e-9, abs_tol=1e-6)
    # slave end: power out of the channel equals (u_in² − v_out²)/2
    xd, v_out = wave_slave_port(b, u_in, tau)
    assert math.isclose(xd * tau, 0.5 * (u_in ** 2 - v_out ** 2), rel_tol=1e-9, abs_tol=1e-6)


def test_echo_measures_the_one_way_delay():
    assert measured_one_way_samples(100.0, 99.0) == 0.0      # co-located
    assert measured_one_way_samples(100.0, 79.0) == 10.0     # 10 samples each way


def test_modes_run_on_python_floats_one_joint():
    p = coupling_params(load_config(None, ["link.delay_ms=0"]))
    for name, mode in oracle_modes.MODES.items():
        s = mode.init(p, 0.0)
        for n in range(5):
            aux = mode.aux(p, SLAVE, s)
            loc = Packet(0.1 * n, 0.2, 0.05, *aux)
            rem = Packet(0.1 * n + 0.01, 0.25, 0.3, *(float(a) for a in aux))
            s, u, diag = mode.command(p, SLAVE, s, loc, rem, 1.0, 1e-3)
            assert type(u) is float and math.isfinite(u), name
            assert len(diag) == 3 and all(type(float(x)) is float for x in diag)


@pytest.mark.timeout(120)
def test_filtered_tdpa_stable_at_50ms_on_the_stiff_wall_where_plain_is_not():
    over = ("link.delay_ms=50", "env.stiffness=2000")
    plain, robust, zero = run_batch([cfg('bilateral.delay_mode="plain"', *over),
                                     cfg('bilateral.delay_mode="filtered_tdpa"', *over),
                                     cfg('bilateral.delay_mode="plain"', "env.stiffness=2000")])
    # plain falls into a sustained high-frequency limit cycle on the wall (it stays bounded)
    assert plain.metrics["chattering"] > 20 * robust.metrics["chattering"]
    assert robust.metrics["stable"]
    assert robust.metrics["chattering"] <= 2.0 * zero.metrics["chattering"]
    assert robust.metrics["force_estimation_error_rms"] < 0.2 * plain.metrics["force_estimation_error_rms"]


def test_history_gives_the_own_state_of_the_echoed_sample_on_floats_and_arrays():
    size = 8
    hf = history_init(size, 0.0)
    ha = history_init(size, np.zeros(2))
    for n in range(20):
        hf = History(ring_put(hf.x1, float(n), 10.0 * n), ring_put(hf.x2, float(n), -1.0 * n))
        ha = History(ring_put(ha.x1, np.full(2, float(n)), np.full(2, 10.0 * n)),
                     ring_put(ha.x2, np.full(2, float(n)), np.full(2, -1.0 * n)))
    n = 19.0
    # sample 15 is kept; one older than the ring gives the oldest kept (12); the current sample,
    # no echo yet, or a future one give the current values (bit-identical to (16) at zero delay)
    for k, want in ((15.0, 150.0), (18.0, 180.0), (3.0, 120.0), (19.0, 999.0), (-1.0, 999.0),
                    (25.0, 999.0)):
        x1, x2 = history_lookup(hf, n, k, 999.0, 0.0)
        assert type(x1) is float and x1 == want, k
        a1, _ = history_lookup(ha, np.full(2, n), np.array([k, k]), np.full(2, 999.0), np.zeros(2))
        np.testing.assert_array_equal(a1, [want, want])


@pytest.mark.timeout(120)
def test_matched_at_10ms_beats_plain_dob_without_plain_asmados_limit_cycle():
    # 8 s covers the first contact (t ≈ 6.03 s) and its transient, where the maximum occurs
    c = lambda *o: load_config(None, ["sim.duration_s=8", "env.stiffness=200", *o])
    d10 = "link.delay_ms=10"
    matched, no_damp, ftdpa, plain, dob, zero = run_batch([
        c('bilateral.delay_mode="matched"', d10),
        c('bilateral.delay_mode="matched"', d10, "bilateral.matched_env_stiffness=0"),
        c('bilateral.delay_mode="filtered_tdpa"', d10),
        c('bilateral.delay_mode="plain"', d10),
        c('bilateral.delay_mode="plain"', 'estimator.kind="dob"', d10),
        c('bilateral.delay_mode="plain"')], record=True)
    comp = "max_sync_error_comp_deg"
    assert plain.metrics["chattering"] > 20 * zero.metrics["chattering"]     # plain's limit cycle
    assert matched.metrics["stable"]
    assert matched.metrics["chattering"] <= 2.0 * zero.metrics["chattering"]
    assert matched.metrics[comp] < dob.metrics[comp]
    assert matched.metrics[comp] < 0.3 * plain.metrics[comp]
    # the contact damping buys part of it ...
    assert matched.metrics[comp] < 0.75 * no_damp.metrics[comp]
    # ... the delay-matched error the rest: in free motion (4.5–5.9 s) filtered_tdpa's master PD
    # fights the transport lag 2·v·d, the delay-matched error does not
    t = matched.traces["t"]
    free = ((t > 4.5) & (t < 5.9))[10:]

    def free_comp(r):
        xm, xs = r.traces["x_m"], r.traces["x_s"]
        return np.max(np.abs(xm[:-10] - xs[10:])[free])
    assert free_comp(matched) < 0.5 * free_comp(ftdpa)


@pytest.mark.timeout(120)
def test_matched_force_channel_keeps_the_tdpa_energy_bound_under_jitter_and_loss():
    r = run(cfg('bilateral.delay_mode="matched"', "env.stiffness=2000", "link.delay_ms=5",
                "link.jitter_ms=8", "link.loss=0.2", 'link.loss_model="gilbert_elliott"'),
            record=True)
    assert r.metrics["stable"]
    tr = r.traces
    for side in "ms":
        assert_tdpa_energy_bound(tr, side)


def test_the_scheduled_delay_ignores_tick_to_tick_jitter_but_follows_a_real_change():
    cp = coupling_params(load_config(None, ["bilateral.delay_smoothing_s=0.2"]), 0.001)
    raw = coupling_params(load_config(None, ["bilateral.delay_smoothing_s=0"]), 0.001)
    rng = np.random.default_rng(7)
    # two processes: the measured one-way delay is 0.5 or 1.0 samples from tick to tick
    d = np.where(rng.random(3000) < 0.3, 1.0, 0.5)
    d[2000:] += 10.0                                     # then the path gets 10 ms slower
    dh = dr = -1.0
    sched, follow = [], []
    for v in d.tolist():
        dh = smoothed_delay(cp, dh, v, True, 0.001)
        dr = smoothed_delay(raw, dr, v, True, 0.001)
        sched.append(dh)
        follow.append(dr)
    sched = np.array(sched)
    assert np.array_equal(np.array(follow), d)           # a time constant of 0: each sample's own
    steady = sched[1000:2000]
    assert steady.max() - steady.min() < 0.06            # not 0.5: the jitter is filtered out
    assert abs(steady.mean() - d[:2000].mean()) < 0.05
    assert abs(sched[-1] - d[2000:].mean()) < 0.1        # a 10-sample change: followed within 1 s
    # nothing echoed yet: held at its start value; a constant delay is passed through exactly
    assert smoothed_delay(cp, -1.0, 3.0, False, 0.001) == -1.0
    h = -1.0
    for _ in range(50):
        h = smoothed_delay(cp, h, 3.0, True, 0.001)
    assert h == 3.0
    # the batch path gives the same numbers
    arr = smoothed_delay(cp, np.array([-1.0, 0.5]), np.array([2.0, 1.0]), np.array([True, True]), 0.001)
    assert arr[0] == smoothed_delay(cp, -1.0, 2.0, True, 0.001)
    assert arr[1] == smoothed_delay(cp, 0.5, 1.0, True, 0.001)
