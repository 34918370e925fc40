"""The MCAP sink: what is put is read back, in order, with its metadata; a full queue drops and
counts instead of blocking; nothing queued before close() is lost; a field without a value is
left out of the message and read back as None."""

from __future__ import annotations

import json
import math

import numpy as np
from mcap.reader import make_reader

from common.log.mcaplog import CLOCK_NOTE, McapSink, read_log
import pytest

pytestmark = pytest.mark.system


def test_every_record_put_before_close_is_in_the_file_in_order(tmp_path):
    path = tmp_path / "a.mcap"
    sink = McapSink(path, metadata={"run": {"role": "master"}})
    ch = sink.channel("/t", "teleop.T", {"i": "integer", "x": "number"})
    for i in range(5000):
        assert sink.put(ch, 1_000_000 + i, {"i": i, "x": i * 0.5})
    sink.metadata("summary", {"n": 5000})          # queued behind the records
    sink.close()
    log = read_log(path)
    got = log.arrays("/t")
    assert list(got["i"]) == list(range(5000))
    # put on CLOCK_MONOTONIC, logged on the wall clock the sink read at its open
    assert list(got["log_time_ns"][:2]) == [sink.wall_offset_ns + 1_000_000,
                                            sink.wall_offset_ns + 1_000_001]
    assert log.wall_offset_ns == sink.wall_offset_ns
    assert list(log.monotonic_ns(got["log_time_ns"][:2])) == [1_000_000, 1_000_001]
    assert log.metadata["run"] == {"role": "master"} and log.metadata["summary"] == {"n": "5000"}
    assert log.metadata["clock"]["log_time"] == CLOCK_NOTE
    assert sink.dropped == 0 and sink.written == 5000


def test_a_full_queue_drops_and_counts_and_never_blocks(tmp_path):
    sink = McapSink(tmp_path / "b.mcap", queue_size=100)
    ch = sink.channel("/t", "teleop.T", {"i": "integer"})
    results = [sink.put(ch, i, {"i": i}) for i in range(20000)]   # far faster than it drains
    sink.close()
    assert sink.dropped == results.count(False) > 0
    got = read_log(tmp_path / "b.mcap").arrays("/t")
    assert len(got["i"]) == sink.written == results.count(True)
    assert list(got["i"]) == sorted(got["i"])                    # kept ones in order


def test_a_field_without_a_value_is_left_out_and_read_back_as_none(tmp_path):
    path = tmp_path / "c.mcap"
    with McapSink(path, threaded=False) as sink:
        ch = sink.channel("/t", "teleop.T", {"i": "integer", "x": "number", "y": "number"})
        for i, y in enumerate([1.5, math.nan, math.inf, -math.inf, None, np.float64("nan"),
                               np.float32("nan")]):
            sink.put(ch, i, {"i": i, "x": 0.25, "y": y})
    with open(path, "rb") as f:
        raw = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages()]
    assert raw[0] == {"i": 0, "x": 0.25, "y": 1.5}
    assert all(m == {"i": i, "x": 0.25} for i, m in enumerate(raw[1:], 1))
    got = read_log(path)
    assert [m["y"] for _, m in got.messages["/t"]] == [1.5] + [None] * 6
    assert np.isnan(got.arrays("/t")["y"][1:]).all()


def test_a_typed_records_null_fields_are_cut_as_the_dict_filter_leaves_them_out():
    """A typed record's null fields (and an arm's arrays holding a NaN) are cut from orjson's
    bytes (the fast path); the result must be byte for byte what the filter of a plain record
    (the reference) writes, for nulls first, last, in a row, all of them, and inside arrays."""
    import random

    import orjson

    from common.log.mcaplog import _cut_nulls, encode
    from common.runtime.records import TickRecord

    rng = random.Random(7)
    fields = TickRecord._fields
    specials = [math.nan, math.inf, -math.inf, None]

    def value(kind):
        if kind == "null":
            return rng.choice(specials)
        if kind == "int":
            return rng.randrange(-5, 10**6)
        if kind == "array":
            a = np.array([rng.uniform(-1e3, 1e3) for _ in range(rng.randrange(1, 9))])
            if rng.random() < 0.3:
                a[rng.randrange(a.size)] = math.nan
            return a
        return rng.uniform(-1e6, 1e6) * 10.0 ** rng.randrange(-12, 3)

    patterns = [["null"] + ["float"] * (len(fields) - 1),
                ["float"] * (len(fields) - 1) + ["null"],
                ["null"] * len(fields),
                ["null", "null"] + ["float"] * (len(fields) - 2)]
    for _ in range(400):
        patterns.append([rng.choice(("null", "float", "float", "int", "array")) for _ in fields])
    cut = exact = 0
    for kinds in patterns:
        rec = TickRecord(*(value(k) for k in kinds))
        fast, reference = encode(rec), encode(rec._asdict())
        assert fast == reference, (kinds, fast, reference)
        assert json.loads(fast) == json.loads(reference)
        if "null" in kinds or any(not np.isfinite(v).all() for v in rec if isinstance(v, np.ndarray)):
            # the cut alone, without the filter behind it, is exact (arrays with a NaN too)
            raw = orjson.dumps(rec._asdict(), option=orjson.OPT_SERIALIZE_NUMPY)
            assert _cut_nulls(raw) == reference
            exact += 1
        cut += "null" in kinds
    assert cut > 300 and exact > 300


def test_a_typed_record_of_another_shape_takes_the_filter():
    """A key or a string holding "null", a nested array, a list with a NaN: not the shape the
    cut reads, so the result is the filter's (and nothing hangs)."""
    from typing import NamedTuple

    from common.log.mcaplog import encode

    class Odd(NamedTuple):
        a: float
        annulled: object
        c: object

    cases = [Odd(1.0, 2, 3.0), Odd(math.nan, 2, "nullable"), Odd(1.0, 'x":[null', math.nan),
             Odd(1.0, np.array([[2.0, math.nan], [3.0, 4.0]]), None), Odd(1.0, [2.0, math.nan], 3),
             Odd(None, math.inf, '{"k":null}')]
    for rec in cases:
        assert encode(rec) == encode(rec._asdict()), rec
        json.loads(encode(rec))


def test_log_times_are_the_wall_clock_read_once_so_a_step_of_it_cannot_send_them_back(
        tmp_path, monkeypatch):
    import time

    path = tmp_path / "w.mcap"
    before = time.time_ns()
    sink = McapSink(path, threaded=False)
    ch = sink.channel("/t", "teleop.T", {"i": "integer"})
    t0 = time.monotonic_ns()
    sink.put(ch, t0, {"i": 0})
    # the wall clock stepped back an hour (NTP, an operator) after the log opened
    real = time.clock_gettime_ns
    monkeypatch.setattr(time, "clock_gettime_ns", lambda clk: real(clk) - 3600 * 10 ** 9)
    monkeypatch.setattr(time, "time_ns", lambda: real(time.CLOCK_REALTIME) - 3600 * 10 ** 9)
    sink.put(ch, t0 + 1000, {"i": 1})
    sink.close()
    monkeypatch.undo()
    log = read_log(path)
    t = log.arrays("/t")["log_time_ns"]
    assert list(np.diff(t)) == [1000]                       # the monotonic time between them
    assert before <= t[0] <= time.time_ns()                 # a date of this run, not of the boot
    assert log.monotonic_ns(t[0]) == t0
