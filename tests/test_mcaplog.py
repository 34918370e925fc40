"""The MCAP sink: what is put is read back, in order, with its metadata; a full queue drops and
counts instead of blocking; nothing queued before close() is lost; a field without a value is
left out of the message and read back as None."""

from __future__ import annotations

import json
import math

import numpy as np
from mcap.reader import make_reader

from common.log.mcaplog import McapSink, read_log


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
    assert list(got["log_time_ns"][:2]) == [1_000_000, 1_000_001]
    assert log.metadata["run"] == {"role": "master"} and log.metadata["summary"] == {"n": "5000"}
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
