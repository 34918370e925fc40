"""A two-process run replayed in one process on its logged timing (`teleop log replay`)."""

import json
import subprocess
from dataclasses import replace

import numpy as np

from conftest import teleop_cmd
from sim.logs.metrics import load_pair
from sim.logs.replay import replay, timing
import pytest

pytestmark = pytest.mark.system


def test_a_two_process_run_replays_bit_for_bit_and_another_estimator_does_not(default_demo):
    # the shipped demo's run (9 s: the operator starts at 4 s, the run moves and reaches the wall)
    demo, _, tmp_path = default_demo
    logs = load_pair([str(tmp_path / "master.mcap"), str(tmp_path / "slave.mcap")])
    for role in ("master", "slave"):
        a = logs[role].arrays(f"/{role}/tick")
        # every deadline the pacer counted as missed is on the tick that followed it
        assert int(a["missed"].sum()) == demo["loop"][role]["overruns"]
        assert np.nanmax(np.abs(a["x_true"])) > 1.0          # the plants moved
        # records keep their deadline: on the 1 ms grid of CLOCK_MONOTONIC
        # (runtime.align_ticks), one period apart plus the deadlines missed in between; their
        # log time is that deadline on the wall clock
        t = a["deadline_ns"]
        assert np.array_equal(a["log_time_ns"] - t, np.full(len(t), logs[role].wall_offset_ns))
        assert np.all(t % 1_000_000 == 0)
        assert np.array_equal(np.diff(t), (a["missed"][1:].astype(np.int64) + 1) * 1_000_000)
    same = replay(logs)
    assert same["max_abs_diff_deg"] == {"master": 0.0, "slave": 0.0}
    other = replay(logs, overrides=["estimator.kind=dob"])
    assert min(other["max_abs_diff_deg"].values()) > 1e-4
    # as if from two hosts (other boot ids: log clocks not comparable): the slave's deadlines
    # come from the clock offset the packets give, which on one host is ~0: the same grid
    two_hosts = {r: replace(d, metadata=dict(d.metadata, run=dict(d.metadata["run"], boot_id=r)))
                 for r, d in logs.items()}
    apart = replay(two_hosts)
    assert apart["max_abs_diff_deg"] == {"master": 0.0, "slave": 0.0}
    assert np.array_equal(apart["deadlines"]["slave"], same["deadlines"]["slave"])
    # the slave killed at its tick 5000 (its log ends there): both replay up to that point
    cut = dict(logs, slave=replace(logs["slave"], messages=dict(
        logs["slave"].messages, **{"/slave/tick": logs["slave"].messages["/slave/tick"][:5000]})))
    part = replay(cut)
    assert part["max_abs_diff_deg"] == {"master": 0.0, "slave": 0.0}
    assert set(part["stopped"]) == {"master"}
    assert part["stopped"]["master"]["missing_packet"] > int(cut["slave"].arrays("/slave/tick")["tx_seq"][-1])
    assert np.isfinite(part["x_true"]["slave"]).all()
    t = timing(logs)
    for role in ("master", "slave"):
        a = logs[role].arrays(f"/{role}/tick")
        assert t[role]["missed_deadlines"] == int(a["missed"][a["t_s"] >= 0].sum())
        assert t[role]["ticks"] == int(np.sum(a["t_s"] >= 0))
    out = subprocess.run([*teleop_cmd(), "log", "replay", str(tmp_path / "master.mcap"),
                          str(tmp_path / "slave.mcap"), "--json"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout)
    assert res["sync_error"]["replayed"] == res["sync_error"]["logged"]


def test_replay_refuses_a_log_pair_it_cannot_replay(tmp_path):
    r = subprocess.run([*teleop_cmd(), "log", "replay", str(tmp_path / "none.mcap"),
                        str(tmp_path / "none2.mcap")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "none.mcap" in r.stderr and "Traceback" not in r.stderr
