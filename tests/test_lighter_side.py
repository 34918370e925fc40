"""The pieces that keep a side's tick light: the adaptive pacer, the gated log writer, the
chunked history ring, per-thread CPU from /proc, and `teleop bench side` on real parts.
None of these tests asserts on time."""

from __future__ import annotations

import random
import threading

import pytest

from common.config import load_config
from common.control.delay_modes import CHUNK, Chunks, _ring_get, _ring_put, history_init
from common.log.mcaplog import McapSink, read_log
from common.runtime.cpu import by_name, name_this_thread, process_cpu_s, thread_cpu_s
from common.runtime.pacer import WAKE_MIN_NS, Pacer


@pytest.mark.parametrize("size", [1, 8, CHUNK, CHUNK + 1, 501])
def test_chunked_ring_reads_back_what_a_flat_ring_holds(size):
    rng = random.Random(size)
    chunked = history_init(size, 0.0).x1
    assert type(chunked) is Chunks
    flat = (0.0,) * size
    for _ in range(400):
        n = float(rng.randrange(0, 5000))
        x = rng.uniform(-1e3, 1e3)
        chunked = _ring_put(chunked, n, x)
        flat = _ring_put(flat, n, x)
        k = float(rng.randrange(0, 5000))
        assert _ring_get(chunked, k) == _ring_get(flat, k)
    assert [_ring_get(chunked, float(i)) for i in range(size)] == list(flat)


def test_a_ring_write_leaves_the_old_ring_as_it_was():
    r0 = history_init(100, 0.0).x1
    r1 = _ring_put(r0, 37.0, 5.0)
    assert _ring_get(r0, 37.0) == 0.0 and _ring_get(r1, 37.0) == 5.0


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
        period_ns = 1_000_000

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
        period_ns = 1_000_000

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


@pytest.mark.timeout(120)
def test_bench_side_runs_both_real_loops_and_logs_every_tick(tmp_path):
    from sim.bench_side import WARMUP_TICKS, bench
    cfg = load_config(None, ["runtime.ramp_s=0.05"])
    res = bench(cfg, 300, "inproc", tmp_path)
    assert set(res["sides"]) == {"master", "slave"}
    for s in res["sides"].values():
        assert set(s) == {"tick_us", "tick_cpu_us", "side_step_us"}
    assert "mcap-writer" in res["threads_cpu"]
    for role in ("master", "slave"):
        ticks = read_log(tmp_path / f"{role}.mcap").arrays(f"/{role}/tick")
        assert len(ticks["seq"]) == WARMUP_TICKS + 300
        assert ticks["phase"][-1] == 2          # coupled: each side heard the other
