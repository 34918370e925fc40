"""The instability guard (common/control/guard.py): the pure step on hand-made commands, on the
simulator's command traces (the paper's experiment and the delay modes never trip it; the paper's
gains on a 5× lighter joint do, within 0.5 s of the oscillation's onset), and in two real
processes on simulated plants, where it is a safe stop with its reason and exit code 3."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from common.config import load_config
from common.control.guard import guard_init, guard_params, guard_step, guard_update
from common.log.mcaplog import read_log
from oracles.guard import guard_trips
from sim.batch.experiment import run_batch

from runtime_support import Sides, free_port

pytestmark = [pytest.mark.system, pytest.mark.timeout(240)]
LIGHT = ["plant.mass=0.0005", "nominal.mass=0.0005"]      # the paper's gains, a 5× lighter joint


def feed(p, us):
    s, why, n = guard_init(), "", None
    for i, u in enumerate(us):
        s, w = guard_step(p, s, float(u))
        if w and not why:
            why, n = w, i
    return why, n


def test_the_guard_trips_on_saturation_and_on_a_limit_cycle_only_after_a_window():
    cfg = load_config(None, [])
    p = guard_params(cfg)
    u_max, win = cfg.bilateral.u_max, p.arm_ticks
    why, n = feed(p, [u_max] * 3 * win)
    assert "saturated" in why and "runtime.guard_saturation_fraction" in why and n == win - 1
    t = np.arange(3 * win) * cfg.runtime.period_s
    why, n = feed(p, 0.9 * u_max * np.sign(np.sin(2 * math.pi * 30 * t)))
    assert "oscillates" in why and "runtime.guard_oscillation_fraction" in why
    # a large steady push with a slow swing, and a small chatter alternating every tick: no trip
    calm = 0.4 * u_max + 0.3 * u_max * np.sin(2 * math.pi * 0.5 * np.arange(20 * win) * 1e-3)
    calm += 0.03 * u_max * (-1.0) ** np.arange(calm.size)
    assert feed(p, calm) == ("", None)
    off = guard_params(load_config(None, ["runtime.guard_window_s=0"]))
    assert feed(off, [u_max] * 3 * win) == ("", None)


def first_trips(cfgs, res, side):
    """Per run: the time of the guard's first trip on `side`'s applied command, and of the
    command's first saturation (nan where none). The guard steps over all runs at once (its
    update takes arrays); the runs share their guard settings and period."""
    p, dt = guard_params(cfgs[0]), cfgs[0].sim.dt_s
    assert all(guard_params(c) == p and c.sim.dt_s == dt for c in cfgs)
    u = np.stack([np.asarray(r.traces[f"u_{side}"], dtype=float).ravel() for r in res])
    s, trip = guard_init(np.zeros(len(cfgs))), np.full(len(cfgs), math.nan)
    for i in range(u.shape[1]):
        s = guard_update(p, s, u[:, i])
        trip[np.asarray(guard_trips(p, s)) & np.isnan(trip)] = i * dt
    out = []
    for k in range(len(cfgs)):
        sat = np.flatnonzero(np.abs(u[k]) >= p.u_max)
        out.append((trip[k], sat[0] * dt if sat.size else math.nan))
    return out


CALM = [[f"estimator.kind={e}"] for e in ("dob", "asmo", "smado", "asmado")] + [
    ["link.delay_ms=10"], ["link.delay_ms=100"]] + [
    [f"bilateral.delay_mode={m}", "link.delay_ms=50"]
    for m in ("tdpa", "predict", "filtered_tdpa", "matched")] + [
    ["bilateral.delay_mode=wave", f"link.delay_ms={d}"] for d in (0, 10, 50)]


def test_the_papers_experiment_and_the_delay_modes_never_trip_it_and_a_light_joint_does():
    # 9 s: the operator's push from 4 s, the contact and the hold against the wall
    cfgs = [load_config(None, [*s, "sim.duration_s=9"]) for s in CALM + [LIGHT]]
    res = run_batch(cfgs, record=True)
    for side in ("m", "s"):
        got = first_trips(cfgs, res, side)
        for sets, (trip, _) in zip(CALM, got[:-1]):
            assert math.isnan(trip), (sets, side, trip)
        trip, onset = got[-1]
        assert onset <= trip <= onset + 0.5, (side, onset, trip)


def test_two_processes_on_a_light_joint_are_stopped_by_the_guard_with_its_reason(tmp_path):
    sides = Sides(tmp_path)
    try:
        ep = f'"tcp/127.0.0.1:{free_port()}"'
        # the receivers' plausibility bounds off: with the defaults the diverging force estimate
        # is rejected first and the pair ends its run in safe mode; on drives whose oscillation
        # stays within plausible values (issue 12's DM-J4310 pair) only the guard is left
        common = ["link.session=guard-test", "runtime.duration_s=8", "runtime.wait_for_peer_s=20",
                  "link.max_remote_force=1e12", "link.max_remote_speed_deg_s=1e12", *LIGHT]
        sides.start("master", *common, f"zenoh.listen=[{ep}]")
        sides.start("slave", *common, f"zenoh.connect=[{ep}]")
        rcs = {r: sides.wait(r, 60) for r in ("master", "slave")}
    finally:
        sides.cleanup()
    assert rcs == {"master": 3, "slave": 3}, [sides.stderr(r)[-800:] for r in rcs]
    summ = {r: json.loads((tmp_path / f"{r}-summary.json").read_text()) for r in rcs}
    own = [r for r in rcs if summ[r]["fault"].startswith(f"{r}: instability guard")]
    assert own, summ
    for r in rcs:
        assert "instability guard" in summ[r]["fault"] and summ[r]["actuator_disabled"]
        assert summ[r]["experiment_s"] < 8.0
    r = own[0]
    tick = read_log(tmp_path / f"{r}.mcap").arrays(f"/{r}/tick")
    u, t = tick["u"], tick["t_s"]
    cfg = load_config(None, [])
    sat = np.flatnonzero(np.abs(u) >= cfg.bilateral.u_max)
    # stopped within 0.5 s of experiment time of the first saturated command (or, where a
    # stalled host made the command oscillate first, on the oscillation before saturating),
    # the joint far inside any soft limit (the shipped CAN files use ±90°)
    why = summ[r]["fault"]
    if sat.size:
        assert t[-1] - t[sat[0]] <= 0.5, (t[sat[0]], t[-1], why)
    else:
        assert "oscillates" in why, why
    assert np.nanmax(np.abs(tick["x1"])) < 90.0


def test_on_an_arm_the_worst_joint_trips_it():
    cfg = load_config(None, [])
    p = guard_params(cfg)
    u_max, win = cfg.bilateral.u_max, p.arm_ticks
    t = np.arange(3 * win) * cfg.runtime.period_s
    cmds = np.stack([0.2 * u_max * np.sin(2 * math.pi * 0.5 * t),
                     0.9 * u_max * np.sign(np.sin(2 * math.pi * 30 * t))], axis=1)
    why, n = feed_arrays(p, cmds)
    assert "oscillates" in why and n is not None
    assert feed_arrays(p, cmds[:, :1].repeat(2, axis=1)) == ("", None)


def feed_arrays(p, rows):
    s, why, n = guard_init(), "", None
    for i, u in enumerate(rows):
        s, w = guard_step(p, s, np.asarray(u))
        if w and not why:
            why, n = w, i
    return why, n



def test_the_crates_oscillation_measure_is_the_oracles():
    """The figure a trip's reason names (`oscillation`, the crate's `guard::oscillation`) against
    the oracle's line (tests/oracles/guard.py) on measures either side of the crossing count:
    within 4 ulps (a square root and a division)."""
    from common.control.guard import oscillation
    from oracles.guard import oscillation as reference
    p = guard_params(load_config())
    rng = np.random.default_rng(5)
    hp2, zc = rng.uniform(0, 40, 200), rng.uniform(0, 8 * p.a, 200)
    got, want = oscillation(p, guard_init()._replace(hp2=hp2, zc=zc)), reference(p, _M(hp2, zc))
    assert np.count_nonzero(want) and np.count_nonzero(want == 0.0)
    np.testing.assert_array_max_ulp(got, want, maxulp=4)
    one = oscillation(p, guard_init()._replace(hp2=4.0, zc=1.0))
    assert type(one) is float and one == pytest.approx(reference(p, _M(4.0, 1.0)), rel=1e-15)


class _M:
    def __init__(self, hp2, zc):
        self.hp2, self.zc = hp2, zc
