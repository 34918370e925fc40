"""The live Foxglove view of a real side (`teleop master --live`) and of a demo pair (`teleop demo
--live`), read by real WebSocket clients of the Foxglove protocol: the channels advertised, the
tick channel's messages decimated to `live.rate_hz` and byte for byte the log's (the same encoder
runs on the same record), and a client that stops reading leaves the loop's queue bounded."""

from __future__ import annotations

import json
import math
import subprocess
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import orjson
import pytest
from mcap.reader import make_reader

from conftest import teleop_cmd
from foxglove_client import read_live
from runtime_support import free_port
from sim.drives.pair import kill_group

pytestmark = [pytest.mark.system, pytest.mark.timeout(180)]

RATE_HZ = 250.0          # every 4th tick of the 1 kHz loop
EVERY = 4
QUEUE = 64
TOPICS = {"/master/tick", "/master/log", "/master/loop", "/master/link"}


def log_messages(path: Path, topic: str) -> dict[int, tuple[int, bytes]]:
    """seq -> (log time, the message's bytes) of a log's tick channel, as written."""
    out = {}
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(topics=[topic]):
            out[orjson.loads(m.data)["seq"]] = (m.log_time, bytes(m.data))
    return out


@pytest.fixture(scope="module")
def side(tmp_path_factory):
    """A 1-s pair over Zenoh; the master serves its live view on a free loopback port, read by
    one client that reads and one that stalls from its subscription on."""
    tmp = tmp_path_factory.mktemp("live")
    port, ep = free_port(), f'"tcp/127.0.0.1:{free_port()}"'
    sets = ["link.session=live-test", "runtime.duration_s=1", "runtime.wait_for_peer_s=30",
            f"live.rate_hz={RATE_HZ}", f"live.queue={QUEUE}"]
    args = {"master": ["--live", str(port), "--set", f"zenoh.listen=[{ep}]"],
            "slave": ["--set", f"zenoh.connect=[{ep}]"]}
    procs, files = {}, []
    stop_stalling = threading.Event()
    try:
        with ThreadPoolExecutor(2) as pool:
            reader = pool.submit(read_live, port, {"/master/tick", "/master/log"})
            stalled = pool.submit(read_live, port, {"/master/tick"}, stalled=stop_stalling)
            for role in ("master", "slave"):
                files.append(open(tmp / f"{role}.stderr.txt", "w"))
                procs[role] = subprocess.Popen(
                    [*teleop_cmd(), role, *args[role], *sum((["--set", s] for s in sets), []),
                     "--log", str(tmp / f"{role}.mcap"), "--summary", str(tmp / f"{role}.json")],
                    stdout=files[-1], stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                    start_new_session=True)
            codes = {r: p.wait(120) for r, p in procs.items()}
            stop_stalling.set()
            got, stall = reader.result(), stalled.result()
    finally:
        stop_stalling.set()
        for p in procs.values():
            if p.poll() is None:
                kill_group(p)
        for f in files:
            f.close()
    assert codes == {"master": 0, "slave": 0}, (tmp / "master.stderr.txt").read_text()[-800:]
    return {"got": got, "stall": stall, "log": tmp / "master.mcap",
            "summary": json.loads((tmp / "master.json").read_text())}


def test_the_side_advertises_its_channels_with_the_logs_schemas(side):
    got = side["got"]
    assert TOPICS <= got.topics(), got.topics()
    by_topic = {c["topic"]: c for c in got.channels.values()}
    assert by_topic["/master/tick"]["schemaName"] == "teleop.Tick"
    assert by_topic["/master/log"]["schemaName"] == "foxglove.Log"
    assert by_topic["/master/loop"]["schemaName"] == "teleop.LoopStats"
    with open(side["log"], "rb") as f:
        schemas = {s.name: json.loads(s.data) for s in make_reader(f).get_summary().schemas.values()}
    assert json.loads(by_topic["/master/tick"]["schema"]) == schemas["teleop.Tick"]
    assert got.server_info.get("name") == "teleop master"


def test_the_tick_channel_is_the_logs_decimated_to_the_configured_rate(side):
    ticks = side["got"].messages.get("/master/tick", [])
    logged = log_messages(side["log"], "/master/tick")
    seqs = [orjson.loads(data)["seq"] for _, data in ticks]
    # every received tick is one of the log's, with its log time and its very bytes
    for (t_ns, data), seq in zip(ticks, seqs):
        assert logged[seq] == (t_ns, data)
    # decimated: every EVERY-th tick, none left out from the first the client got to the run's
    # last; the count fits the rate (loosely at the start: the client's subscription may come
    # after the first ticks on a busy host)
    assert seqs and seqs[0] % EVERY == 0
    assert seqs == list(range(seqs[0], max(logged) + 1, EVERY))
    streamed = math.ceil(len(logged) / EVERY)
    assert 0.25 * streamed <= len(seqs) <= streamed, (len(seqs), len(logged))
    assert side["summary"]["stream"]["live"]["every"] == EVERY


def test_the_events_are_foxglove_logs(side):
    logs = [orjson.loads(d) for _, d in side["got"].messages.get("/master/log", [])]
    texts = [m["message"] for m in logs]
    # the run's last events (the first ones may come before the client's subscription does)
    assert any(t.startswith("stop: ") for t in texts), texts     # done, or the other side was
    assert any(t.startswith("disabled") for t in texts), texts
    assert all(m["name"] == "master" and set(m) >= {"timestamp", "level", "file", "line"}
               for m in logs)


def test_a_client_that_stops_reading_leaves_the_loops_queue_bounded(side):
    stream = side["summary"]["stream"]
    # the stalled client got at most its first messages, while the reader got the run
    assert len(side["stall"].messages.get("/master/tick", [])) < len(
        side["got"].messages.get("/master/tick", []))
    # the SDK's per-client queue absorbed the stall: the loop's queue never filled
    assert stream["queue"] == QUEUE and stream["queued_max"] < QUEUE and stream["dropped"] == 0
    assert "errors" not in stream
    # and the loop kept its log whole: every tick of the run is in it
    assert side["summary"]["log_dropped"] == 0
    assert len(log_messages(side["log"], "/master/tick")) == side["summary"]["ticks"]


def test_a_bad_live_endpoint_is_one_line_and_exit_2(tmp_path):
    r = subprocess.run([*teleop_cmd(), "master", "--live", "localhost:http",
                        "--log", str(tmp_path / "m.mcap")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--live 'localhost:http'" in lines[0], r.stderr


def test_the_demo_serves_both_sides_on_one_server(tmp_path):
    port = free_port()
    with ThreadPoolExecutor(1) as pool:
        # bounds for a busy host: the demo's start-up and run (the reader ends when it does)
        reader = pool.submit(read_live, port, {"/master/tick", "/slave/tick"}, 150.0, 160.0)
        # each side declares its channels before its loop starts, so the client subscribes
        # while the sides wait for each other
        r = subprocess.run([*teleop_cmd(), "demo", "--duration", "3", "--json", "--out",
                            str(tmp_path), "--live", str(port)],
                           capture_output=True, text=True, timeout=170)
        got = reader.result()
    assert r.returncode == 0, r.stderr[-800:]
    # both sides' channels, as docs/foxglove-layout.json needs them, from one server
    assert {f"/{s}/{c}" for s in ("master", "slave") for c in ("tick", "log")} <= got.topics(), (
        got.topics(), r.stderr[-400:])
    for role in ("master", "slave"):
        logged = log_messages(tmp_path / f"{role}.mcap", f"/{role}/tick")
        ticks = got.messages.get(f"/{role}/tick", [])
        assert ticks, (role, {t: len(m) for t, m in got.messages.items()})
        for t_ns, data in ticks:
            assert logged[orjson.loads(data)["seq"]] == (t_ns, data)
    live = json.loads(r.stdout)["live"]
    assert live["received"] > 0 and live["malformed"] == 0
