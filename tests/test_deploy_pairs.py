"""Every shipped real-motor pair in deploy/ runs coupled against simulated drives: `teleop master`
and `teleop slave` with the shipped motor file of their side, real Zenoh on loopback, each side's
simulated drive (built from the same file) in the side's process on a python-can virtual bus
(`sim.drives.side`: a third process for the drives overruns this 2-core host at 1 kHz).

Substituted: the bus (interface, channel), the Zenoh endpoints and the one-host network
settings of the simulated runs, and the host-stall timeouts (watchdog, reply, missed replies)
that a loaded 2-core CI host needs; the rest (ranges, profile, ids, scale, limits, protocol,
io mode, the motor's [identified] model and the gains derived from it) is the file's. The run is
short: a 6 s run, a push into the wall and back (a short form of Table I), each simulated drive
running the joint its file's [identified] block describes (DM-J4310: its datasheet inertia, 8×
lighter than the paper's joint).

In `make realtime` the DM-J4310 pair is also judged against the in-process simulator of what it
has (`sim.commands.demo.drive_reference_metrics`): that joint's plant, the MIT reply's 16/12-bit
fields at the file's ranges, the reply's age of one sample (it answers the previous command), at
the pair's Zenoh delay. The simulator with exact, current states on that plant comes out at
0.4x the pair's max sync error: on a joint this light the one-sample age of the CAN measurement
doubles it, and no tuning stands in for modelling it."""

from __future__ import annotations

import pytest

import realtime_runs as rr

from common.config import load_config
from sim.drives.pair import kill_group

from test_deploy import FAMILIES, motor_file

pytestmark = [pytest.mark.system, pytest.mark.timeout(200)]

SHORT = ['operator.kind="script"', "operator.script=[[2.0, 0.0], [3.5, 5.0], [5.0, 5.0], [5.5, 0.0]]",
         "runtime.duration_s=6"]
# A loaded 2-core host stalls a process for tens of ms now and then; the shipped 20 ms host
# watchdog and 3 ms reply timeout are for a real-time host
STALLS = ["can.watchdog_timeout_s=0.5", "can.reply_timeout_s=0.05", "can.max_missed_replies=200",
          "can.sim.timeout_s=0.6", "can.drive_timeout_ms=0"]
# the one-host network settings of the simulated runs (deploy/*-can-sim.toml): Zenoh's threads
# below the loops, the loop emptying the receive ring itself
NETWORK = ['zenoh.receive="poll"', "zenoh.rt_priority=9"]
ATTEMPTS = 3
# the operator moves the master 5° and holds it against the wall at 3°: the slave follows within
# a tenth of that (the paper-plant simulator run: about 0.02°; MIT's 12-bit velocity field at the
# AK80-6's ±76 rad/s range, 2.1 deg/s a step, is the coarsest)
MAX_SYNC_DEG = 0.5
# the figure: the DM-J4310 pair within 25 % of the simulator of what it has
WITHIN = 0.25
REFERENCE_FAMILIES = ("dm4310",)
# The simulated drives stand for hardware (these keys are theirs, not the motor's): their bus
# thread at SCHED_FIFO above the sides' loops (10), no added reply latency and, for ODrive,
# estimates only when polled (the files poll each tick): else the drive's thread wakes for its
# own timers beside the side's loop
# drives set up as their files say (`teleop can regs --write`): a side checks them before it waits
SIM_DRIVE = ["can.sim.rt_priority=11", "can.sim.reply_latency_s=0", "can.sim.encoder_period_s=0",
             'can.sim.registers="config"']
DRIVES = {"master": ["can.sim.operator=true", *SIM_DRIVE], "slave": ["can.sim.wall=true", *SIM_DRIVE]}


def drive_sets(family: str) -> dict[str, list[str]]:
    """DRIVES, each drive's plant the joint of its side's file (SI at the shaft)."""
    out = {}
    for role, sets in DRIVES.items():
        i = load_config(motor_file(role, family)).identified
        out[role] = [*sets, f"can.sim.inertia_kg_m2={i.inertia_kg_m2}",
                     f"can.sim.damping_nm_s_rad={i.damping_nm_s_rad}",
                     f"can.sim.coulomb_nm={i.coulomb_nm}"]
    return out


def run_family(family: str, tmp_path_factory) -> tuple[dict, dict, list]:
    """Up to ATTEMPTS runs of the family's pair (`realtime_runs`): a stall of the loaded VM (tens
    of ms) at the wall's contact breaks a run, and the guard then stops it, rightly; the last
    run that passed, else the last completed one (a judged one first)."""
    from sim.commands.demo import drive_reference_metrics, run_can_pair
    from sim.logs.metrics import pair_metrics
    files = {r: motor_file(r, family) for r in ("master", "slave")}
    protocol = load_config(files["master"]).actuator.kind

    def run(i):
        out = tmp_path_factory.mktemp(f"pair-{family}")
        started: list = []
        try:
            cfg, pair = run_can_pair(protocol, [*STALLS, *NETWORK, *SHORT], out, None, started,
                                     drives="in-side", role_configs=files,
                                     drive_sets=drive_sets(family))
        finally:
            for p in started:
                if p.poll() is None:
                    kill_group(p)
        pm = pair_metrics([str(p) for p in pair["logs"].values()], cfg.runtime.period_s,
                          cfg.runtime.duration_s, truth=pair["truth"])
        m = pm["metrics"]
        if rr.JUDGING and family in REFERENCE_FAMILIES:       # a 6-s simulation: judged only
            drive = load_config(files["master"], drive_sets(family)["master"])
            m["reference"] = drive_reference_metrics(cfg, drive, m["one_way_delay_ms"],
                                                     pair["summaries"])
        return m, pair

    tried = rr.attempts(run, passed, kept_up, figures, deadlines=6000, n=ATTEMPTS)
    m, pair = rr.completed(tried, f"{family} pair").result
    return m, pair, tried


def passed(got) -> bool:
    m = got[0]
    ok = bool(m["stable"]) and m["max_sync_error_deg"] < MAX_SYNC_DEG
    if "reference" in m:
        ref = m["reference"]["max_sync_error_deg"]
        ok = ok and abs(m["max_sync_error_deg"] - ref) <= WITHIN * ref
    return ok


def figures(got) -> dict:
    m, pair = got
    out = {"max_sync_error_deg": m["max_sync_error_deg"], "stable": m["stable"],
           "overruns": {r: s["loop"]["overruns"] for r, s in pair["summaries"].items()}}
    if "reference" in m:
        ref = m["reference"]
        out.update(reference_max_sync_deg=ref["max_sync_error_deg"],
                   ratio=m["max_sync_error_deg"] / ref["max_sync_error_deg"],
                   reference_samples={"delay": ref["delay_samples"],
                                      "measurement_age": ref["measurement_age_samples"]})
    return out


def kept_up(got) -> bool:
    return rr.host_kept_up({r: s["loop"] for r, s in got[1]["summaries"].items()})


@pytest.fixture(scope="module", params=FAMILIES)
def family_run(request, tmp_path_factory):
    return request.param, *run_family(request.param, tmp_path_factory)


def test_each_shipped_motor_pair_runs_coupled_on_simulated_drives(family_run):
    family, m, pair, attempts = family_run
    for role, s in pair["summaries"].items():
        kinds = [e.get("kind") for e in s.get("events", [])]
        assert "ramp" in kinds, (role, kinds)                       # it coupled
    # stable, and neither fault nor guard, whenever the host kept up (a stall holds a torque;
    # the guard then stops the run)
    for a in attempts:
        if a.result is not None and a.kept_up:
            assert a.result[0]["stable"], a.figures
            for role, s in a.result[1]["summaries"].items():
                kinds = [e.get("kind") for e in s.get("events", [])]
                assert not any(k in ("fault", "guard") for k in kinds), (role, kinds)


@pytest.mark.realtime
def test_each_shipped_motor_pair_tracks_within_its_bound(family_run):
    family, _, _, attempts = family_run
    also = (f" and {WITHIN:.0%} of the simulator of its motor, its sensing and its link"
            if family in REFERENCE_FAMILIES else "")
    rr.judge(attempts, f"{family} pair within {MAX_SYNC_DEG} deg{also}")
