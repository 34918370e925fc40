"""Master and slave as two real processes over Zenoh on loopback, against the simulator."""

import json
import re
import subprocess

import pytest

import realtime_runs as rr
from conftest import teleop_cmd
from demo_support import demo_matching

pytestmark = pytest.mark.system


def test_two_processes_run_the_experiment_coupled_and_replayable(default_demo):
    # ASMADO, the default: the run test_replay.py replays too (DOB's two processes against the
    # simulator: the CAN pairs of test_can_teleop.py)
    d, _, _ = default_demo
    two, inp = d["two_process"], d["in_process"]
    assert two["stable"] and inp["stable"]
    # the contact at t ≈ 6 s is inside the 9 s window: the error is the contact transient's
    assert two["max_sync_error_deg"] > 0.003
    for role in ("master", "slave"):
        lp = d["loop"][role]
        # experiment time is wall time: ticks run plus deadlines missed cover the 9 s
        assert lp["ticks"] + lp["overruns"] > 0.97 * 9000 and "p99" in lp["period_jitter_us"]
    assert d["link"]["delay_samples_used_in_process"]["m2s"] >= 1   # two loops: at least a sample
    # the processes ran the simulator's code on their timing: the replay gives the run again
    assert d["replay"]["identical"], d["replay"]
    # beside it the simulator at the link the pair measured (sim.logs.metrics.measured_link)
    assert d["in_process_measured_link"]["stable"]
    assert d["in_process_measured_link"]["max_sync_error_deg"] > 0.003
    assert "measured_link_error" not in d, d["measured_link_error"]


@pytest.mark.realtime
def test_two_processes_match_the_simulator_at_the_measured_delay(default_demo):
    rr.judge(default_demo[1], "ASMADO: two processes within 25 % of the simulator")


@pytest.fixture(scope="module")
def delayed_demo(tmp_path_factory):
    # at 10 ms the delay, not the tick-to-tick jitter of ±1 sample, sets ASMADO's error
    return demo_matching(tmp_path_factory.mktemp("delayed"), "estimator.kind=asmado",
                         "link.delay_ms=10")


def test_injected_10ms_delay_is_measured_and_simulated(delayed_demo):
    d, _, out = delayed_demo
    ow, dt = d["link"]["one_way_delay_ms"], 0.001
    for role, direction in (("slave", "m2s"), ("master", "s2m")):
        summary = json.loads((out / f"{role}-summary.json").read_text())
        link = summary["link"]
        # the whole log kept; how much of it the writer wrote past its gate, said
        assert summary["log_dropped"] == 0 and summary["log_ungated"] >= 0, summary
        # each message's delay at delivery is its arrival's plus exactly the injected 10 ms,
        # whatever the host added before it arrived
        held = link["one_way_ms"]["p50"] - link["arrival_ms"]["p50"]
        assert held == pytest.approx(10.0, abs=1e-3), link
        # the age of the value a tick used is at least the injected delay (how much more, a
        # late tick can change: judged in the realtime test below)
        assert 10.0 <= ow[direction]["p50_ms"], (ow, link)
        # the simulator ran at that measured delay, in whole samples
        assert d["link"]["delay_samples_used_in_process"][direction] == max(
            1, int(round(ow[direction]["p50_ms"] * 1e-3 / dt))), d["link"]
    assert d["replay"]["identical"], d["replay"]
    two, inp = d["two_process"], d["in_process"]
    assert two["stable"] and inp["stable"]


@pytest.mark.realtime
def test_injected_10ms_delay_matches_the_delayed_simulation(delayed_demo):
    d, _, out = delayed_demo
    if rr.summary_kept_up(d):
        ow, dt = d["link"]["one_way_delay_ms"], 0.001
        for role, direction in (("slave", "m2s"), ("master", "s2m")):
            link = json.loads((out / f"{role}-summary.json").read_text())["link"]
            # the age of the value a tick used: delivered, then taken at the next tick
            assert ow[direction]["p50_ms"] <= link["one_way_ms"]["p50"] + dt * 1e3 + 0.1, (ow, link)
    rr.judge(delayed_demo[1], "10 ms: two processes within 25 % of the delayed simulator")


def test_a_run_that_loses_the_link_says_so_beside_the_comparison(tmp_path):
    # 20-packet loss bursts against a 5 ms timeout: the sides go to safe mode now and then
    sets = ["estimator.kind=dob", "link.timeout_ms=5", "link.loss=0.2",
            "link.loss_model=gilbert_elliott", "link.burst_length=20"]
    r = subprocess.run([*teleop_cmd(), "demo", "--duration", "3", "--out", str(tmp_path),
                        *sum((["--set", s] for s in sets), [])],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    warn = [ln for ln in r.stdout.splitlines() if ln.startswith("warning: the link was lost")]
    assert len(warn) == 1, r.stdout
    m = re.search(r"lost \(.*\) (\d+) times at the master and (\d+) at the slave", warn[0])
    assert m and int(m.group(1)) > 0 and int(m.group(2)) > 0, warn
