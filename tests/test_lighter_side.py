"""The pieces that keep a side's tick light: the adaptive pacer, the gated log writer, per-thread
CPU from /proc, and `teleop bench side` on real parts.
None of these tests asserts on time."""

from __future__ import annotations

import random
import threading

import numpy as np
import pytest

from common.config import load_config
from common.log.mcaplog import McapSink, read_log
from common.runtime.cpu import by_name, name_this_thread, process_cpu_s, thread_cpu_s
from common.runtime.pacer import WAKE_MIN_NS, Pacer

pytestmark = pytest.mark.system


def test_adaptive_spin_stays_between_its_floor_and_the_cap():
    p = Pacer(0.001, spin_us=80.0, adaptive=True)
    p.start()
    for _ in range(200):
        p.wait()
    assert WAKE_MIN_NS <= p.wake_ns <= 80_000
    assert p.summary()["spin_us"] == round(p.wake_ns / 1e3, 1)
    fixed = Pacer(0.001, spin_us=80.0, adaptive=False)
    fixed.start()
    for _ in range(20):
        fixed.wait()
    assert fixed.wake_ns == 80_000


class _Clock:
    """A loop's deadline as the gate sees it (`next_ns`, `period_ns`)."""

    def __init__(self, next_ns: int, period_ns: int = 1_000_000):
        self.next_ns, self.period_ns = next_ns, period_ns


def test_a_gated_writer_loses_nothing_and_writes_once_the_loop_stops(tmp_path):
    import time
    sink = McapSink(tmp_path / "g.mcap", flush_interval_s=0.05)
    cid = sink.channel("/t", "T", {"i": "integer"})
    held = _Clock(0)                    # a loop whose last deadline is long past

    class Near:                         # a loop always just before its deadline
        period_ns = 10**15              # so long that no delay of the writer's makes it stopped

        @property
        def next_ns(self):          # always inside the guard before the deadline
            return time.perf_counter_ns() + 100_000

    sink.gate(Near())
    for i in range(50):
        sink.put(cid, i + 1, {"i": i})
    time.sleep(0.1)
    assert sink.written == 0            # held back while the loop is at its deadline
    sink.gate(held)                     # a loop that stopped ticking gates nothing
    deadline = time.monotonic() + 10.0
    while sink.written < 50 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sink.written == 50
    sink.close()
    assert [m["i"] for _, m in read_log(tmp_path / "g.mcap").messages["/t"]] == list(range(50))


def test_a_gated_writer_drains_everything_at_close(tmp_path):
    import time

    class Near:
        period_ns = 10**15

        @property
        def next_ns(self):
            return time.perf_counter_ns() + 100_000

    sink = McapSink(tmp_path / "c.mcap")
    cid = sink.channel("/t", "T", {"i": "integer"})
    sink.gate(Near())
    for i in range(30):
        sink.put(cid, i + 1, {"i": i})
    sink.close()
    assert len(read_log(tmp_path / "c.mcap").messages["/t"]) == 30


def test_thread_cpu_names_threads_and_sums_by_name():
    ready, done = threading.Event(), threading.Event()
    tids = []

    def worker():
        name_this_thread("lighter-test")
        tids.append(threading.get_native_id())
        ready.set()
        done.wait(10)

    ts = [threading.Thread(target=worker) for _ in range(2)]
    for t in ts:
        t.start()
    try:
        while len(tids) < 2:
            ready.wait(10)
            ready.clear()
        now = thread_cpu_s()
        assert all(now[t][0] == "lighter-test" for t in tids)
        assert threading.get_native_id() in now
        before = {t: (name, 0.0) for t, (name, _) in now.items()}
        shares = by_name(before, now, 1.0)
        assert shares["lighter-test"] == pytest.approx(sum(now[t][1] for t in tids))
        assert process_cpu_s() is not None and process_cpu_s(2**22 + 7) is None
    finally:
        done.set()
        for t in ts:
            t.join(10)


# the link's timeout beyond any stall of a loaded host: "coupled" then says each side heard
# the other, which a stall cannot change (a 50-ms stall would otherwise end in safe mode)
NO_STALL_TIMEOUT = ["link.timeout_ms=10000"]


@pytest.mark.timeout(120)
def test_bench_side_runs_both_real_loops_and_logs_every_tick(tmp_path):
    from sim.bench.side import WARMUP_TICKS, bench
    cfg = load_config(None, [*NO_STALL_TIMEOUT, "runtime.ramp_s=0.05"])
    res = bench(cfg, 300, tmp_path)
    assert set(res["sides"]) == {"master", "slave"}
    for s in res["sides"].values():
        assert set(s) == {"tick_us", "tick_cpu_us", "side_step_us"}
    assert "mcap-writer" in res["threads_cpu"]
    for role in ("master", "slave"):
        ticks = read_log(tmp_path / f"{role}.mcap").arrays(f"/{role}/tick")
        assert len(ticks["seq"]) == WARMUP_TICKS + 300
        assert ticks["phase"][-1] == 2          # coupled: each side heard the other


@pytest.mark.timeout(120)
def test_bench_side_parts_time_each_call_of_the_tick_and_leave_the_run_as_it_was(tmp_path):
    from sim.bench.side import INNER, PARTS, WARMUP_TICKS, bench
    cfg = load_config(None, [*NO_STALL_TIMEOUT, "runtime.ramp_s=0.05"])
    res = bench(cfg, 300, tmp_path, parts=True)
    for s in res["sides"].values():
        parts = s["parts_us"]
        # every part of PARTS was called (the in-process link has the transport calls too)
        assert set(parts) == {*PARTS, *INNER, "other"}
        for name in PARTS:
            assert parts[name]["mean"] > 0.0, name
        # the parts are inside the tick: what is left is never negative, and the transport's
        # calls are inside the link's
        assert parts["other"]["p50"] >= 0.0
        assert parts["transport_send"]["mean"] <= parts["link_publish"]["mean"]
        assert parts["transport_pull"]["mean"] <= parts["link_receive"]["mean"]
    for role in ("master", "slave"):        # the timed loop ran as the loop runs
        ticks = read_log(tmp_path / f"{role}.mcap").arrays(f"/{role}/tick")
        assert len(ticks["seq"]) == WARMUP_TICKS + 300 and ticks["phase"][-1] == 2


def test_bench_side_runs_an_arm_and_logs_every_joint(tmp_path):
    from sim.batch.arm import arm_overrides
    from sim.bench.side import WARMUP_TICKS, bench
    cfg = load_config(None, [*NO_STALL_TIMEOUT, "runtime.ramp_s=0.05", *arm_overrides(3)])
    res = bench(cfg, 100, tmp_path)
    assert res["joints"] == 3
    for role in ("master", "slave"):
        ticks = read_log(tmp_path / f"{role}.mcap").arrays(f"/{role}/tick")
        assert ticks["x1"].shape == (WARMUP_TICKS + 100, 3)
        assert ticks["phase"][-1] == 2


def test_the_guard_on_a_float_says_what_it_says_on_a_one_joint_array():
    # the float path skips numpy; it must trip at the same tick with the same reason
    import math

    import numpy as np

    from common.control.guard import guard_init, guard_params, guard_step
    from oracles.guard import guard_trips
    cfg = load_config(None, [])
    p = guard_params(cfg)
    u_max, win = cfg.bilateral.u_max, p.arm_ticks
    t = np.arange(3 * win) * cfg.runtime.period_s
    for cmds in ([u_max] * 3 * win, 0.9 * u_max * np.sign(np.sin(2 * math.pi * 30 * t)),
                 0.3 * u_max * np.sin(2 * math.pi * 0.5 * t), [math.nan] * 3 * win):
        got = []
        for wrap in (float, lambda u: np.array([u])):
            s, trips = guard_init(), []
            for i, u in enumerate(cmds):
                s, why = guard_step(p, s, wrap(float(u)))
                if why:
                    trips.append((i, why))
            got.append(trips[:3])
        assert got[0] == got[1]
    # an arm: the early return for joints all under their thresholds changes no trip, and a
    # NaN joint is a trip of its own, at once, that never hides another joint's
    arm = np.stack([0.2 * u_max * np.sin(2 * math.pi * 0.5 * t),
                    0.9 * u_max * np.sign(np.sin(2 * math.pi * 30 * t)),
                    np.where(t >= t[win // 2], math.nan, 0.0)], axis=1)
    for cols in ([0], [0, 1], [0, 2], [0, 1, 2], [2, 1]):
        s, trips = guard_init(), []
        for i, u in enumerate(arm[:, cols]):
            s, why = guard_step(p, s, u)
            if why:
                trips.append((i, why))
            assert bool(why) == bool(guard_trips(p, s).any()), (cols, i)
        nan_at = cols.index(2) if 2 in cols else None
        osc_at = cols.index(1) if 1 in cols else None
        if nan_at is None and osc_at is None:
            assert trips == []
            continue
        first = win // 2 if nan_at is not None else win - 1
        assert trips[0][0] == first, cols
        for i, why in trips[:3]:
            assert (f"joint {nan_at}'s measures are not a number" in why) == (nan_at is not None)
            # the oscillating joint is named once the guard is armed, beside the NaN one
            assert (f"guard (joint {osc_at}): the command oscillates" in why) == \
                (osc_at is not None and i >= win - 1), (cols, i, why)
        if osc_at is not None:
            assert any(i >= win - 1 and f"(joint {osc_at})" in why for i, why in trips), cols
    # one joint: NaN is a trip too, worded without a joint
    s, why = guard_step(p, guard_init(), math.nan)
    assert why == "instability guard: the measures are not a number (a non-finite command)"


def test_the_links_encoder_writes_the_bytes_encode_writes():
    import hashlib

    import numpy as np

    from common.packet import Packet
    from transport import wire
    key = bytes(range(32))
    for k in (key, None):
        enc = wire.Encoder("slave", 77, k)
        for pk in (Packet(1.0, -2.5, 3.0, 0.1, 0.2, 0.3), Packet(np.float64(1.5), 2, 3.0),
                   Packet(np.arange(3.0), np.ones(3), 2.0),
                   Packet(*np.linspace(-4.0, 4.0, 48).reshape(6, 8)), Packet(np.zeros(3), 1.0, 2.0)):
            for seq in (1, 2):          # the reused buffer holds nothing of the last message
                fields = (seq, 10**12 + seq, 4, 10**11, 1000, pk, 7, 10**15, 10**14)
                want = wire.encode(wire.Message("slave", 77, seq, 10**12 + seq, 4, 10**11, 1000,
                                                pk, 7, 10**15, 10**14), k)
                assert enc.encode(*fields) == want
        assert wire.mac(k, b"abc") == hashlib.blake2b(b"abc", key=k or b"", digest_size=16,
                                                      person=b"teleop.state.v2").digest()
    with pytest.raises((TypeError, ValueError)):
        wire.Encoder("master", 1, key).encode(1, 1, 0, 0, 0, Packet("x", 0.0, 0.0), 0, 1, 0)


def test_the_decoders_finite_check_rejects_what_the_per_value_check_does():
    import math

    from common.packet import Packet
    from transport import wire
    key = bytes(range(32))
    big = 1e308       # finite values whose sum overflows: accepted, not taken for non-finite
    cases = [((big, 0.0, 0.0, big, big, 0.0), True), ((math.nan, 0.0, 0.0), False),
             ((0.0, 0.0, 0.0, math.inf, -math.inf, 0.0), False), ((0.0, 0.0, 0.0, -math.inf), False)]
    for seq, (vals, ok) in enumerate(cases, 1):
        dec = wire.Decoder("s", "master", key)
        data = wire.encode(wire.Message("master", dec.session_id, seq, 10, 0, 0, 0, Packet(*vals),
                                        0, 5, 0), key)
        got = dec.decode(data)
        assert (got is not None) == ok, vals
        assert dec.rejections["nonfinite"] == (0 if ok else 1)


@pytest.mark.parametrize("role", ["master", "slave"])
@pytest.mark.parametrize("running", [True, False])
@pytest.mark.parametrize("substeps", [1, 2, 3])
@pytest.mark.parametrize("operator", [[], ["operator.scale=0.85", "operator.phase_s=0.5"],
                                      ["operator.kind=constant", "operator.target_deg=2.5"],
                                      ["plant.coulomb=0.01", "plant.cogging=0.02"],
                                      ["sim.integrator=euler"]])
def test_the_process_plant_gives_what_the_reference_integrator_gives(role, running, substeps,
                                                                      operator):
    """SimActuator's plant (the crate's, `common/core/src/plant.rs`) against the Python
    integrator the simulated CAN drives still use (`sim.batch.models.integrate`) on the same states, commands and times, for the
    operator's and the wall's side, before and after the experiment's clock starts; the
    paper's operator, one scaled and delayed as an arm's joint is, a constant push, a rough
    joint and the Euler integrator."""
    from sim.batch.actuator import SimActuator
    from sim.batch.models import (integrate, operator_force, operator_params, plant_params,
                                  wall_force, wall_params)
    cfg = load_config(None, [f"sim.substeps={substeps}", "env.wall_position=2.0", *operator])
    act = SimActuator(cfg, role)
    pp, op, wp = plant_params(cfg), operator_params(cfg), wall_params(cfg)
    if role == "master":
        def force(x, v, t):
            return operator_force(op, x, v, t if running else 0.0)
    else:
        def force(x, v, t):
            return wall_force(wp, x, v)
    rng = random.Random(substeps)
    for i in range(3000):
        t0 = rng.uniform(0.0, 16.0) if i % 7 else 4.5 + 0.001 * i
        x, v = rng.uniform(-1.0, 6.5), rng.uniform(-80.0, 80.0)
        u = rng.uniform(-2.0, 2.0)
        t0 = t0 if running else 0.0
        want = integrate(pp, x, v, u, force, t0, act.dt, cfg.sim.substeps, cfg.sim.integrator)
        # two writings of one step (1/M a factor in the crate, a divisor in the reference):
        # the acceleration's terms (a stiff contact, 80 deg/s of damping) reach 1e3 times the
        # result, so an ulp of theirs is ~1e-14 of the state: within 1e-12, a wrong equation is
        # off by far more
        got = act.plant.step1(x, v, u, t0, act.dt, 1, not running)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12, err_msg=f"step {i}")
