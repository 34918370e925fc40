"""`teleop bench log` on real MCAP logs, and the log writer's gate it measures: ticks that leave
no gap for a message must not hold the writer back until the queue drops. No test asserts on
time."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import numpy as np

from common.errors import LogError
from common.log import mcaplog
from common.log.mcaplog import McapSink
from common.runtime.records import JOINT_FIELDS, TickRecord, tick_fields
from sim.bench import log as bench_log
import pytest

pytestmark = pytest.mark.system


def _record(i: int, joints: int = 1) -> TickRecord:
    vals = [math.sin(0.01 * i + k) for k in range(len(TickRecord._fields))]
    r = TickRecord(*vals)._replace(seq=i, missed=0, tx_seq=i, remote_seq=i - 1, newest_seq=i - 1,
                                   playout_late=0, playout_behind=0, phase=3, x_h=math.nan)
    if joints > 1:
        r = r._replace(**{k: np.full(joints, getattr(r, k)) for k in JOINT_FIELDS})
    return r


def _log(path, n: int, joints: int = 1, role: str = "slave"):
    with McapSink(path, threaded=False) as sink:
        cid = sink.channel(f"/{role}/tick", "teleop.Tick" if joints == 1 else
                           f"teleop.Tick{joints}", tick_fields(joints))
        for i in range(n):
            sink.put(cid, i + 1, _record(i, joints))
    return path


def test_a_logs_tick_records_come_back_as_the_typed_records_the_loop_wrote(tmp_path):
    for joints in (1, 3):
        path = _log(tmp_path / f"t{joints}.mcap", 40, joints)
        records, topic, got_joints = bench_log.tick_records(str(path), 25)
        assert (topic, got_joints, len(records)) == ("/slave/tick", joints, 25)
        for i, r in enumerate(records):
            want = _record(i, joints)
            # the encoding of each record is the one the loop's own record has
            assert mcaplog.encode(r) == mcaplog.encode(want)
            assert math.isnan(r.x_h if joints == 1 else r.x_h[0])


def test_bench_log_reports_each_compression_and_the_writer_it_fed(tmp_path):
    path = _log(tmp_path / "s.mcap", 300)
    out = subprocess.run([sys.executable, "-m", "common.cli.main", "bench", "log", str(path),
                          "--json", "--seconds", "0.2", "--records", "300", "--tick-us", "100"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert (d["topic"], d["joints"], d["records"]) == ("/slave/tick", 1, 300)
    hot = d["hot"]
    for name in bench_log.COMPRESSIONS:
        assert hot[f"add_message_us_{name}"] > 0
    # the chunks are compressed as named: a slow sine compresses, and zstd more than lz4
    assert hot["file_bytes_zstd"] < hot["file_bytes_lz4"] < hot["file_bytes_none"]
    assert hot["file_bytes_none"] > hot["json_bytes"]        # the records plus MCAP's framing
    for part in ("paced", "beside_loop"):
        p = d[part]
        assert p["put"] == p["written"] and p["dropped"] == 0   # every record put, written
        assert 0 < p["written_while_paced"] <= p["put"] <= 200
    assert d["beside_loop"]["tick_us"] == 100.0


def test_bench_log_refuses_a_missing_log_a_log_without_ticks_and_bad_options(tmp_path):
    other = tmp_path / "o.mcap"
    with McapSink(other, threaded=False) as sink:
        sink.put(sink.channel("/x", "X", {"a": "number"}), 1, {"a": 1.0})
    tick = _log(tmp_path / "t.mcap", 10)
    foreign = tmp_path / "f.mcap"                       # a /slave/tick of strings
    with McapSink(foreign, threaded=False) as sink:
        sink.put(sink.channel("/slave/tick", "X", {"x1": "string"}), 1, {"x1": "left"})
    for args, says in (([str(tmp_path / "none.mcap")], "cannot open MCAP log"),
                       ([str(other)], "has no tick records"),
                       ([str(tick), "--seconds", "0"], "--seconds 0.0"),
                       ([str(tick), "--tick-us", "2000"], "--tick-us 2000.0"),
                       ([str(foreign)], "is not a tick record"),
                       ([str(tmp_path)], "cannot open MCAP log")):
        out = subprocess.run([sys.executable, "-m", "common.cli.main", "bench", "log", *args],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, (args, out.stderr)
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and says in lines[0], (args, out.stderr)


class _Shut:
    """A loop always inside its tick, as the gate sees it: its deadline just past, and a
    period so long that no delay of the writer's thread makes it look stopped."""
    period_ns = 10**15

    @property
    def next_ns(self):
        return time.perf_counter_ns() - 1


class _ShortGap:
    """A loop always 1 ms before its deadline, with a 10-ms period: inside the gate's usual
    guard (0.2 period + 50 µs), outside the GATE_GUARD_NS a writer that is behind keeps."""
    period_ns = 10_000_000

    @property
    def next_ns(self):
        return time.perf_counter_ns() + 1_000_000


def _put(sink, cid: int, ids) -> None:
    for i in ids:
        sink.put(cid, i + 1, {"i": i})


def _wait_written(sink, n: int) -> None:
    deadline = time.monotonic() + 10.0
    while sink.written < n and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.05)


def test_a_writer_behind_uses_the_gap_up_to_the_deadline_and_never_the_tick(tmp_path,
                                                                              monkeypatch):
    monkeypatch.setattr(mcaplog, "GATE_BACKLOG", 100)
    sink = McapSink(tmp_path / "g.mcap", queue_size=20000)
    assert (sink._backlog(), sink._through()) == (100, 10000)
    cid = sink.channel("/t", "T", {"i": "integer"})
    sink.gate(_ShortGap())
    _put(sink, cid, range(60))
    time.sleep(0.1)
    assert sink.written == 0                            # not behind: the usual guard holds
    _put(sink, cid, range(60, 400))
    _wait_written(sink, 301)
    # behind, it wrote in the gap down to just below the backlog, none through a shut gate
    assert sink.pending == 99 and sink.written == 301 and sink.ungated == 0
    sink.close()
    assert len(mcaplog.read_log(tmp_path / "g.mcap").messages["/t"]) == 400


def test_a_writer_held_back_by_ticks_that_leave_no_gap_writes_past_the_gate_and_drops_nothing(
        tmp_path, monkeypatch):
    monkeypatch.setattr(mcaplog, "GATE_BACKLOG", 100)
    sink = McapSink(tmp_path / "b.mcap", flush_interval_s=0.05, queue_size=400)
    assert (sink._backlog(), sink._through()) == (100, 200)
    cid = sink.channel("/t", "T", {"i": "integer"})
    sink.gate(_Shut())
    _put(sink, cid, range(150))
    time.sleep(0.1)
    assert sink.written == 0 and sink.ungated == 0      # behind, but no gap: held back
    _put(sink, cid, range(150, 399))
    _wait_written(sink, 200)
    # written down to just below half the queue, through a gate that never opened
    assert sink.pending == 199 and sink.written == 200 == sink.ungated
    # and flushed on time meanwhile: on disk, readable, before the sink is closed
    deadline = time.monotonic() + 10.0
    on_disk = 0
    while on_disk < 200 and time.monotonic() < deadline:
        time.sleep(0.02)
        try:
            on_disk = len(mcaplog.read_log(tmp_path / "b.mcap").messages.get("/t", []))
        except LogError:                # nothing flushed yet: not a readable log so far
            pass
    assert on_disk == 200
    sink.close()                                        # the rest at close
    assert [m["i"] for _, m in mcaplog.read_log(tmp_path / "b.mcap").messages["/t"]] == \
        list(range(399))
    assert sink.dropped == 0


def test_behind_the_writer_looks_again_when_the_tick_is_expected_to_end(tmp_path):
    class Loop:
        period_ns = 100_000_000                         # 100 ms, its ticks 30 ms

        def __init__(self, next_ns):
            self.next_ns, self.last_compute_ns = next_ns, 30_000_000

    sink = McapSink(tmp_path / "r.mcap", threaded=False)
    loop = Loop(time.perf_counter_ns() + 10_000_000)    # 10 ms before its deadline
    sink.gate(loop)
    assert sink._retry_s(False) == mcaplog.GATE_RETRY_S
    wait = sink._retry_s(True)                          # the deadline, then the tick
    assert 0.040 - 0.005 <= wait <= 0.040 + mcaplog.GATE_MARGIN_NS * 1e-9
    loop.next_ns = time.perf_counter_ns() - 50_000_000  # a tick longer than the last
    assert sink._retry_s(True) == mcaplog.GATE_LATE_S
    sink.close()
