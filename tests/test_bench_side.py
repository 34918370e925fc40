"""`teleop bench side --link zenoh`: the floor's two processes and the two sides' over a real
Zenoh link, each ending by itself, and its arguments refused in one line. No figure is judged
here (the bench prints them; tests never assert on time)."""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from conftest import teleop_cmd

pytestmark = pytest.mark.system


def bench_side(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([*teleop_cmd(), "bench", "side", *args], capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


@pytest.mark.timeout(300)
def test_sixteen_joints_over_zenoh_report_each_side_beside_the_floor_and_end():
    from common.config import load_config
    from sim.batch.arm import arm_overrides
    from sim.bench.side import INNER, PARTS, _timed_ticks
    from transport import wire
    # a stall of the host is no lost link here (the run is judged on ending, not on timing)
    r = bench_side("--link", "zenoh", "--json", "--joints", "16", "--duration", "1", "--parts",
                   "--set", "link.timeout_ms=10000")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["link"] == "zenoh" and res["joints"] == 16
    timed = _timed_ticks(load_config(None, arm_overrides(16)), 1.0)
    fl = res["floor"]
    assert fl["bytes"] == wire.size(16)          # the floor puts a 16-joint message's size
    assert 0 < fl["tick_cpu_us"]["p50"] <= fl["tick_cpu_us"]["p99"] and fl["cpu"] > 0
    pids = []
    for proc in fl["processes"].values():
        # the ticks of the timed deadlines (a stalled host misses some) and each heard the other
        assert 0 < proc["ticks"] <= timed and proc["received"] > 0
        pids.append(proc["pid"])
    assert set(res["sides"]) == {"master", "slave"}
    for s in res["sides"].values():
        # whichever side ends its experiment first, the other ends with it
        assert s["stop_reason"] in ("experiment done", "the other side stopped"), s
        assert 0 < s["ticks"] <= timed, s
        for k in ("tick_cpu_us", "tick_us"):
            assert 0 < s[k]["p50"] <= s[k]["p99"] <= s[k]["max"]
        assert s["cpu"] > 0 and "mcap-writer" in s["threads_cpu"]
        # each part of the tick was timed in the side's own process, Zenoh's calls inside it
        assert set(s["parts_us"]) == {*PARTS, *INNER, "other"}
        assert all(s["parts_us"][k]["mean"] > 0 for k in (*PARTS, *INNER)), s["parts_us"]
        assert s["over_floor_us"] == pytest.approx(s["tick_cpu_us"]["p50"] - fl["tick_cpu_us"]["p50"],
                                                   abs=0.11)
        pids.append(s["pid"])
    assert len(set(pids)) == 4 and os.getpid() not in pids
    for pid in pids:                                # every child ended by itself
        assert not os.path.exists(f"/proc/{pid}"), pid


@pytest.mark.parametrize("args, says", [
    (["--joints", "17"], "--joints: 17 is not in 1-16"),
    (["--link", "zenoh", "--duration", "0.2"], "--duration: 0.2 s leaves no ticks to time"),
    (["--ticks", "0"], "--ticks: 0 must be ≥ 1"),
    # refused in a child (each opens its own Zenoh session): the other is ended, not waited for
    (["--link", "zenoh", "--duration", "1", "--set", 'zenoh.config_file="/no/such.json5"'],
     "process failed (exit 2): teleop: error: config key 'zenoh.config_file'"),
])
def test_bad_arguments_are_refused_in_one_line(args, says):
    r = bench_side(*args, timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    assert says in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
