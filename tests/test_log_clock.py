"""Logs that line up: a pair's log times on one wall-clock axis, the clock offset `teleop log
info` reports for a pair, and the readers (replay, metrics, info) on logs of the old encoding
(CLOCK_MONOTONIC log times) and on logs of two hosts whose wall clocks differ."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from conftest import teleop_cmd
from demo_support import demo
from sim.logs.metrics import clock_offset, load_pair, logs_metrics
from sim.logs.replay import replay

pytestmark = pytest.mark.system

# The offset `teleop log info` estimates assumes equal delays both ways; on one host both
# directions cross one loopback, and each side's first use of a packet is quantised to its
# ticks on the same 1 ms grid, so the medians differ by less than a period: half that is the
# estimate's error. A period is the bound (stalls move a few packets, not the medians).
OFFSET_TOLERANCE_MS = 1.0
# a two-second demo in which the plants move: the operator pushes the master 5 deg from 0.2 s
MOVING = ("operator.kind=script", "operator.script=[[0.2, 0.0], [0.8, 5.0], [2.0, 5.0]]")


def rewrite(src: Path, dst: Path, shift_ns: int = 0, old: bool = False, boot_id: str | None = None
            ) -> Path:
    """`src` written again: log times moved by `shift_ns` (a wall clock set otherwise); `old`:
    in the encoding from before wall-clock logs (log times on CLOCK_MONOTONIC, no ``clock``
    record, no ``deadline_ns`` in the tick records); `boot_id`: as if from another host."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = list(reader.iter_attachments())
        messages = list(reader.iter_messages())
    anchor = metadata.get("clock")
    back = int(anchor["realtime_ns"]) - int(anchor["monotonic_ns"]) if old else 0
    if old:
        metadata.pop("clock")
    clock = metadata.get("clock")
    if clock is not None:
        clock["realtime_ns"] = str(int(clock["realtime_ns"]) + shift_ns)
    if boot_id is not None:
        metadata["run"]["boot_id"] = boot_id
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start(profile="teleop", library="test")
        schemas = {}
        for sid, s in summary.schemas.items():
            data = s.data
            if old and s.name.startswith("teleop.Tick"):
                schema = json.loads(data)
                del schema["properties"]["deadline_ns"]
                data = json.dumps(schema).encode()
            schemas[sid] = w.register_schema(s.name, s.encoding, data)
        chans = {cid: w.register_channel(c.topic, c.message_encoding, schemas[c.schema_id])
                 for cid, c in summary.channels.items()}
        for name, md in metadata.items():
            w.add_metadata(name, md)
        for a in attachments:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for _, channel, m in messages:
            data = m.data
            if old and channel.topic.endswith("/tick"):
                rec = orjson.loads(data)
                rec.pop("deadline_ns", None)
                data = orjson.dumps(rec)
            t = m.log_time - back + shift_ns
            w.add_message(chans[channel.id], t, data, t)
        w.finish()
    return dst


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """A short demo pair (the operator moves the master from 0.2 s on), and the wall
    clock read before and after it."""
    out = tmp_path_factory.mktemp("clock")
    before = time.time_ns()
    summary = demo(out, *MOVING, duration=2)
    after = time.time_ns()
    return {"out": out, "summary": summary, "before": before, "after": after,
            "paths": [str(out / "master.mcap"), str(out / "slave.mcap")]}


def test_a_pairs_log_times_are_on_one_wall_clock_axis_within_the_reported_offset(pair):
    logs = load_pair(pair["paths"])
    for role, d in logs.items():
        assert d.wall_clock
        times = np.concatenate([np.array([t for t, _ in msgs], dtype=np.int64)
                                for msgs in d.messages.values()])
        # dates of the run, not of the host's boot
        assert pair["before"] <= times.min() and times.max() <= pair["after"], role
        a = d.arrays(f"/{role}/tick")
        # each tick keeps its monotonic deadline; its log time is that instant on the wall clock
        assert a["deadline_ns"].dtype == np.int64
        assert np.array_equal(a["log_time_ns"] - a["deadline_ns"],
                              np.full(len(a["deadline_ns"]), d.wall_offset_ns))
        assert np.array_equal(d.monotonic_ns(a["log_time_ns"]), a["deadline_ns"])
    r = subprocess.run([*teleop_cmd(), "log", "info", "--json", *pair["paths"]],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    infos = json.loads(r.stdout)
    off = infos[0]["clock_offset"]
    assert off == infos[1]["clock_offset"] and off["same_boot"] and off["wall_clock"]
    # ticks of the two sides at one deadline (one host: one CLOCK_MONOTONIC grid) are logged
    # the reported offset apart: exactly the anchors' difference, which log info gives on one
    # boot beside the estimate from the link's stamps (judged against it in
    # `test_the_estimated_offset_is_the_exact_one_within_a_period`)
    m, s = logs["master"].arrays("/master/tick"), logs["slave"].arrays("/slave/tick")
    common, im, is_ = np.intersect1d(m["deadline_ns"], s["deadline_ns"], return_indices=True)
    assert len(common) > 1000
    apart_ms = (m["log_time_ns"][im] - s["log_time_ns"][is_]) / 1e6
    assert np.all(apart_ms == apart_ms[0])
    assert apart_ms[0] == pytest.approx(off["exact_offset_ms"], abs=1e-6)
    assert min(off["n_s2m"], off["n_m2s"]) >= 16 and np.isfinite(off["offset_ms"])
    text = subprocess.run([*teleop_cmd(), "log", "info", *pair["paths"]], capture_output=True,
                          text=True, timeout=120).stdout
    assert f"{off['offset_ms']:+.3f} ms, estimated from the link's stamps" in text
    assert f"one boot: {off['exact_offset_ms']:+.3f} ms exactly" in text


@pytest.mark.realtime
def test_the_estimated_offset_is_the_exact_one_within_a_period(pair):
    # the estimate assumes equal delays both ways, which a loaded host's stalls break (a side
    # that stalls uses the other's packets late): a figure against a bound, `make realtime`
    paths = pair["paths"]
    logs = load_pair(paths)
    off = clock_offset(logs["master"], logs["slave"])
    exact_ms = (logs["master"].wall_offset_ns - logs["slave"].wall_offset_ns) / 1e6
    assert abs(off["offset_ms"] - exact_ms) <= OFFSET_TOLERANCE_MS, (off, exact_ms)
    ahead_ns = 3_700_000_000
    two = two_hosts(pair, ahead_ns)
    assert abs(clock_offset(two["master"], two["slave"])["offset_ms"] + ahead_ns / 1e6
               - exact_ms) <= OFFSET_TOLERANCE_MS
    # the slave's deadlines put on the master's experiment clock as on one host
    assert np.array_equal(replay(two)["deadlines"]["slave"], replay(logs)["deadlines"]["slave"])


def test_a_log_of_the_old_encoding_still_reads_replays_and_gives_the_same_metrics(pair, tmp_path):
    new = load_pair(pair["paths"])
    paths = [str(rewrite(Path(p), tmp_path / Path(p).name, old=True)) for p in pair["paths"]]
    old = load_pair(paths)
    for role in ("master", "slave"):
        assert not old[role].wall_clock and old[role].wall_offset_ns == 0
        assert "deadline_ns" not in old[role].arrays(f"/{role}/tick")
        # the old log times are the new ones' deadlines: CLOCK_MONOTONIC
        assert np.array_equal(old[role].arrays(f"/{role}/tick")["log_time_ns"],
                              new[role].arrays(f"/{role}/tick")["deadline_ns"])
    a, b = replay(new), replay(old)
    assert a["max_abs_diff_deg"] == b["max_abs_diff_deg"] == {"master": 0.0, "slave": 0.0}
    for role in ("master", "slave"):
        assert np.array_equal(a["deadlines"][role], b["deadlines"][role])
    ma = logs_metrics(new, 0.001, 2.0)["metrics"]
    mb = logs_metrics(old, 0.001, 2.0)["metrics"]
    assert ma["max_sync_error_deg"] > 0 and ma == mb
    r = subprocess.run([*teleop_cmd(), "log", "replay", *paths, "--json"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and json.loads(r.stdout)["identical"], r.stderr[-2000:]
    info = subprocess.run([*teleop_cmd(), "log", "info", "--json", *paths], capture_output=True,
                          text=True, timeout=120)
    assert info.returncode == 0, info.stderr[-2000:]
    got = json.loads(info.stdout)
    assert [i["log_time"] for i in got] == ["CLOCK_MONOTONIC"] * 2
    assert got[0]["clock_offset"]["exact_offset_ms"] == 0.0


def two_hosts(pair, ahead_ns: int) -> dict:
    """The pair as if the slave ran on another host whose wall clock is `ahead_ns` ahead: only
    the link's stamps relate the two logs."""
    slave = Path(pair["paths"][1])
    moved = rewrite(slave, slave.with_name(f"slave-ahead-{ahead_ns}.mcap"), shift_ns=ahead_ns,
                    boot_id="other-host")
    return load_pair([pair["paths"][0], str(moved)])


def test_logs_of_two_hosts_whose_wall_clocks_differ_replay_and_report_the_estimate(pair):
    ahead_ns = 3_700_000_000
    logs = two_hosts(pair, ahead_ns)
    # the replay's order is causal whatever the offset's error, so it is bit for bit
    apart = replay(logs)
    assert apart["max_abs_diff_deg"] == {"master": 0.0, "slave": 0.0}
    m = logs_metrics(logs, 0.001, 2.0)
    assert m["align"] == "seq" and m["metrics"]["max_sync_error_deg"] > 0
    r = subprocess.run([*teleop_cmd(), "log", "info", "--json", logs["master"].path,
                        logs["slave"].path], capture_output=True, text=True, timeout=120)
    off = json.loads(r.stdout)[0]["clock_offset"]
    assert not off["same_boot"] and off["exact_offset_ms"] is None
    assert off["offset_ms"] == pytest.approx(
        clock_offset(logs["master"], logs["slave"])["offset_ms"], abs=1e-9)
    # the logs' offset is the estimate's: the slave's 3.7 s ahead are in it, stalls or not
    # (an estimate's error is the difference of two one-way delays, under a second)
    assert abs(off["offset_ms"] + ahead_ns / 1e6) < 1000.0
