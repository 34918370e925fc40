"""A full teleoperation run over CAN: `teleop slave` and `teleop master` driving simulated
drives with actuator.kind = odrive / mit and talking over Zenoh on loopback; the synchronisation
error from the logs (true state from the drives' traces) against the simulated-plant run: the
in-process simulator at the Zenoh delay the logs show. Each drive serves a python-can virtual
bus in its side's process (`sim.drives.side`): two processes in all, which this 2-core host keeps at
1 kHz (with the drives in a third process over udp_multicast the three overrun hundreds of
deadlines a run). And SIGTERM to the master ends both sides and both drives, each in a process
of its own on a udp_multicast bus (teleop can simulate), see their disable frame."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest

import realtime_runs as rr

from transport.ports import free_port
from sim.commands.demo import run_can_pair, summarize, teleop_argv
from common.log.mcaplog import read_log
from sim.drives.pair import DRIVE_DRAIN_S, ROLE_CONFIGS, bus_sets, kill_group, spawn, start_drive, stop_process, \
    unique_bus

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]




def last_enabled(trace_path) -> list[int]:
    tr = read_log(trace_path).arrays("/drive/truth")
    return [int(v) for v in tr["enabled"][-3:]]


# 9-s runs per protocol at most. The pair is two busy processes on a 2-CPU machine that other
# jobs share; when they oversubscribe it the loops overrun and a run can leave the 25 % band.
# This test is a smoke test of the whole chain, not the issue's figure ("within 25 % in 9 of
# 10 runs"): that is measured by repeated runs, see docs/results.md.
ATTEMPTS = 3


def within_25(r: dict) -> bool:
    two, inp = r["two_process"], r["in_process"]
    return bool(two["stable"] and inp["stable"] and abs(two["max_sync_error_deg"] - inp[
        "max_sync_error_deg"]) <= 0.25 * inp["max_sync_error_deg"])


def can_figures(r: dict) -> dict:
    return {"max_sync_two": r["two_process"]["max_sync_error_deg"],
            "max_sync_inproc": r["in_process"]["max_sync_error_deg"],
            "max_sync_inproc_can_age": r["in_process_with_can_age"]["max_sync_error_deg"],
            "samples": r["link"]["delay_samples_used_in_process"], "loss": r["link"]["loss"],
            "overruns": {k: v["overruns"] for k, v in r["loop"].items()},
            "link_lost": r["link"]["link_lost_events"],
            "cycle_p50_us": {k: v.get("p50_us") for k, v in r["can"]["cycle_us"].items()},
            "lead_s": r["can"]["operator_clock_lead_s"]}


@pytest.fixture(scope="module", params=["odrive", "mit"])
def can_run(request, tmp_path_factory):
    """9-s runs over CAN per protocol (shared by the tests below), until one comes within 25 %
    of the simulated-plant run, or ATTEMPTS are used (`realtime_runs`); every attempt is printed
    and is in the failure message, none hidden. The tests below check the run that passed, else
    the last completed one (a judged one first)."""
    protocol = request.param

    def run(i):
        out = tmp_path_factory.mktemp(f"can-{protocol}")
        started: list = []
        try:
            cfg, pair = run_can_pair(protocol, ["runtime.duration_s=9", "estimator.kind=dob"],
                                     out, None, started, drives="in-side")
            return cfg, pair, summarize(cfg, pair, out, protocol)
        finally:
            for p in started:
                if p.poll() is None:
                    kill_group(p)

    tried = rr.attempts(run, lambda got: within_25(got[2]), lambda got: rr.summary_kept_up(got[2]),
                        lambda got: {"protocol": protocol, **can_figures(got[2])}, 9000, ATTEMPTS)
    cfg, pair, r = rr.completed(tried, f"CAN {protocol}").result
    return cfg, pair, r, tried


def test_can_pair_runs_the_experiment_and_measures_every_cycle(can_run):
    cfg, pair, r, _ = can_run
    two, can = r["two_process"], r["can"]
    # the run is the paper's: the operator acted only once coupled, the contact is in the window
    assert can["operator_clock_lead_s"] < 4.0 - cfg.runtime.ramp_s
    assert two["max_sync_error_deg"] > 0.003 and r["in_process"]["stable"]
    for role in ("master", "slave"):
        lp = r["loop"][role]
        # the loop met or counted every deadline of the 9 s, and made a CAN cycle per tick
        assert lp["ticks"] + lp["overruns"] > 0.97 * 9.0 / cfg.runtime.period_s
        assert can["cycle_us"][role]["n"] >= 0.95 * lp["ticks"] - 400   # ticks before enable
        assert can["cycle_us"][role]["p50_us"] <= can["cycle_us"][role]["max_us"]
        assert can["counters"][role]["fault"] == ""
        # nothing but its own drive's replies on the side's bus
        assert can["counters"][role]["foreign"] == 0
        assert last_enabled(pair["truth"][role])[-1] == 0  # the drive saw the disable frame
    # the reference runs at the Zenoh age; the bound beside it adds the CAN measurement age
    for d in ("m2s", "s2m"):
        assert r["link"]["delay_samples_used_in_process"][d] == r["link"]["zenoh_delay_samples"][d]
        assert r["link"]["delay_samples_with_can_age"][d] == r["link"]["zenoh_delay_samples"][d] + 1


@pytest.mark.realtime
def test_can_pair_comes_within_25_percent_of_the_simulated_plant_run_in_one_of_three(can_run):
    """At least one of ATTEMPTS runs within 25 % of the simulated-plant run (the in-process
    simulator at the measured Zenoh delay). What fails it: a pair that does not reproduce the
    simulator (wrong scaling, measurement age or truth), or one that cannot keep its 1 kHz cycle
    on this machine three times in a row."""
    rr.judge(can_run[3], f"CAN {can_run[0].actuator.kind}")


def test_sigterm_to_the_master_stops_both_sides_and_disables_both_drives(tmp_path, procs):
    protocol = "mit"
    group, port = unique_bus()
    sets = {r: bus_sets(r, group, port, protocol) for r in ("master", "slave")}
    traces = {r: tmp_path / f"{r}-drive.mcap" for r in sets}
    drives = [start_drive(r, protocol, sets[r], traces[r], 60, procs, tmp_path / f"{r}-drive.txt")
              for r in ("slave", "master")]
    ep = f'"tcp/127.0.0.1:{free_port()}"'
    zen = {"master": f"zenoh.listen=[{ep}]", "slave": f"zenoh.connect=[{ep}]"}
    sides = {}
    for role in ("slave", "master"):
        argv = [*teleop_argv(), role, "--config", str(ROLE_CONFIGS[role]),
                *sum((["--set", s] for s in [*sets[role], zen[role], "runtime.duration_s=30"]), []),
                "--log", str(tmp_path / f"{role}.mcap"),
                "--summary", str(tmp_path / f"{role}.json")]
        err = open(tmp_path / f"{role}.txt", "w")
        sides[role] = spawn(argv, 60, procs, stdout=err, stderr=subprocess.STDOUT)
        err.close()
    # wait until the master's drive is commanded while enabled (coupled or not), then SIGTERM
    end = time.monotonic() + 30
    while time.monotonic() < end and not (tmp_path / "master.mcap").exists():
        time.sleep(0.1)
    time.sleep(3.0)
    os.kill(sides["master"].pid, signal.SIGTERM)      # `timeout` passes it on to teleop
    rcs = {r: p.wait(timeout=30) for r, p in sides.items()}
    time.sleep(DRIVE_DRAIN_S)                          # let the drives work off frames in flight
    for d in drives:
        stop_process(d)
    assert rcs == {"master": 0, "slave": 0}, [(tmp_path / f"{r}.txt").read_text() for r in rcs]
    summ = {r: json.loads((tmp_path / f"{r}.json").read_text()) for r in rcs}
    assert summ["master"]["stop_reason"] == "signal SIGTERM"
    assert summ["slave"]["stop_reason"] == "the other side stopped"
    for r in rcs:
        assert summ[r]["actuator"]["enabled"] is False and summ[r]["actuator"]["fault"] == ""
        assert last_enabled(traces[r])[-1] == 0        # the drive got the disable frame
