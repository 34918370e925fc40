"""An 8-joint arm per side over CAN: `teleop master` and `teleop slave`, each an arm of eight
MIT joints (`actuator.kind = "mit"`, `joints = 8`, one `CanArm`) on one CAN FD bus of its own (a
python-can virtual bus) served by eight simulated Damiao drives in the side's process
(`python -m sim.drives.side`), coupled over Zenoh on loopback. And the same arm on one classic
1 Mbit/s bus is refused before any bus opens, with the one line of the bus-load check."""

from __future__ import annotations

import json
import subprocess
import sys
import uuid

import numpy as np
import pytest

import realtime_runs as rr

from common.config import load_config
from common.control import side as sd
from common.errors import TeleopError
from common.log.mcaplog import read_log
from sim.commands.demo import teleop_argv
from sim.drives.pair import ROLE_CONFIGS, kill_group, spawn
from transport.ports import free_port

pytestmark = [pytest.mark.system, pytest.mark.timeout(150)]

JOINTS = 8
DURATION_S = 5.0
PERIOD_S = 0.001




def arm_sets(role: str, channel: str, fd: bool) -> list[str]:
    """`role`'s arm of JOINTS MIT joints on its one bus: consecutive ids from the role's own."""
    first = load_config(ROLE_CONFIGS[role], []).can.motor_id
    joints = ", ".join(f"{{can.motor_id={first + i}}}" for i in range(JOINTS))
    return ['actuator.kind="mit"', 'can.interface="virtual"', f'can.channel="{channel}"',
            "can.bus_options=[]", f"can.fd={'true' if fd else 'false'}", f"joints={JOINTS}",
            f"joint=[{joints}]", f"runtime.period_s={PERIOD_S:g}"]


def side_argv(role: str, sets: list[str], tmp_path) -> list[str]:
    return [role, "--config", str(ROLE_CONFIGS[role]), *sum((["--set", s] for s in sets), []),
            "--log", str(tmp_path / f"{role}.mcap"), "--summary", str(tmp_path / f"{role}.json")]


# An eight-joint side's tick takes 1.5-4 ms on this 2-core VM (its eight drives' threads in the
# process; issue 15): the loop skips the deadlines it missed, and the link's 50 ms timeout (for a
# real-time host) would keep the pair in safe mode through the stalls, so the test allows 200 ms
STALLS = ["link.timeout_ms=200"]
ATTEMPTS = 3      # this shared 2-core VM stalls a process now and then: a run whose sides never
                 # stay coupled long enough is printed and run once more, never hidden


def run_pair(tmp_path, procs: list) -> dict:
    """Slave and master, each `sim.drives.side` (its 8 drives on its own virtual CAN FD bus),
    for DURATION_S; their exit codes, summaries and tick logs."""
    ep = f'"tcp/127.0.0.1:{free_port()}"'
    zen = {"master": f"zenoh.listen=[{ep}]", "slave": f"zenoh.connect=[{ep}]"}
    bound = DURATION_S + 60.0
    sides = {}
    for role in ("slave", "master"):        # the slave first: the master's operator starts at
        sets = [*arm_sets(role, f"arm-{role}-{uuid.uuid4().hex[:8]}", fd=True), zen[role],
                f"runtime.duration_s={DURATION_S:g}",      # its drives' enable
                *STALLS]
        out = open(tmp_path / f"{role}.txt", "w")
        sides[role] = spawn([sys.executable, "-m", "sim.drives.side",
                             *side_argv(role, sets, tmp_path)], bound, procs, stdout=out,
                            stderr=subprocess.STDOUT)
        out.close()
    rcs = {r: p.wait(timeout=bound + 20) for r, p in sides.items()}
    text = {r: (tmp_path / f"{r}.txt").read_text() for r in rcs}
    if set(rcs.values()) == {3}:
        # a safety stop (the guard, at this host's stalls: a run that did not keep its deadlines
        # holds each torque for several periods): a broken run, its overruns said
        summ = {r: json.loads((tmp_path / f"{r}.json").read_text()) for r in rcs}
        raise TeleopError("; ".join(f"{r}: {s['fault']}, {s['loop']['overruns']} overruns"
                                    for r, s in summ.items()))
    assert rcs == {"master": 0, "slave": 0}, text
    return {r: (json.loads((tmp_path / f"{r}.json").read_text()),
                read_log(tmp_path / f"{r}.mcap").arrays(f"/{r}/tick")) for r in rcs}


@pytest.fixture(scope="module")
def arm_run(tmp_path_factory) -> tuple[dict, rr.Attempt, list[rr.Attempt]]:
    """Up to ATTEMPTS runs (`realtime_runs`), until the sides stayed coupled 0.1 s; the last
    completed run (one that passed first), its attempt and every attempt."""
    started: list = []

    def run(i):
        got = run_pair(tmp_path_factory.mktemp(f"arm-run{i}"), started)
        return {"run": got, "loops": {r: s["loop"] for r, (s, _) in got.items()},
                "coupled": {r: int(np.sum(t["phase"] == sd.COUPLED)) for r, (_, t) in got.items()}}

    try:
        tried = rr.attempts(run, lambda g: min(g["coupled"].values()) >= 0.1 / PERIOD_S,
                            lambda g: rr.host_kept_up(g["loops"]),
                            lambda g: {"coupled_ticks": g["coupled"], "overruns": {
                                r: lp["overruns"] for r, lp in g["loops"].items()}},
                            deadlines=int(DURATION_S / PERIOD_S), n=ATTEMPTS)
    finally:
        for p in started:
            if p.poll() is None:
                kill_group(p)
    chosen = rr.completed(tried, "8-joint CAN arm")
    return chosen.result["run"], chosen, tried


def test_an_8_joint_arm_on_can_fd_runs_and_answers_every_joint(arm_run):
    run, _, _ = arm_run
    for role, (summ, _) in run.items():
        assert summ["joints"] == JOINTS
        act = summ["actuator"]
        assert act["fault"] == "" and act["enabled"] is False, act
        assert len(act["joints"]) == JOINTS and len(act["buses"]) == 1
        (load,) = act["bus_load"].values()         # one CAN FD bus carries the arm at 1 kHz
        assert load <= 0.8
        # send all, then collect: every joint answered (nearly) every command of the run
        sent = next(iter(act["buses"].values()))["sent"]
        replies = [j["replies"] for j in act["joints"]]
        assert min(replies) > 0.95 * sent / JOINTS, (replies, sent)
    assert np.all(np.ptp(run["master"][1]["x1"], axis=0) > 0.5)   # the operator moved every joint


@pytest.mark.realtime
def test_an_8_joint_arm_on_can_fd_stays_coupled(arm_run):
    # coupled, every joint: both sides were coupled for 0.1 s at least
    rr.judge(arm_run[2], "8-joint CAN arm coupled 0.1 s")


@pytest.mark.realtime
def test_each_slave_joint_of_the_arm_follows_its_master_joint(arm_run):
    """The slave's drives have no operator, so each slave joint moved only by the coupling, and
    it followed its master joint within a fraction of that joint's motion. A run that did not
    is skipped if the host did not keep up with it (`realtime_runs`): an eight-joint tick here is
    1.5-4 ms, and a loop that skipped a third of its deadlines (a slow spell of this VM) holds
    each torque 2-3 periods."""
    run, chosen, _ = arm_run
    figures = chosen.figures
    m, s = run["master"][1], run["slave"][1]
    on = s["phase"] == sd.COUPLED
    reach, moved = np.ptp(m["x1"], axis=0), np.ptp(s["x1"], axis=0)
    err = np.nanmax(np.abs(s["x1"][on] - s["remote_x1"][on]), axis=0)
    followed = bool(np.all(moved > 0.5 * reach) and np.all(err < 0.3 * reach))
    if not followed and not chosen.kept_up:
        pytest.skip(f"the arm's run was not judged: a loop missed more than "
                    f"{rr.MAX_MISSED_FRACTION:.1%} of its deadlines: {figures}; moved {moved}, "
                    f"error {err}, master reach {reach}")
    assert followed, (moved, err, reach, figures)


def test_the_same_arm_on_one_classic_bus_is_refused_with_one_line(tmp_path):
    """No drive runs: the load check refuses the arm before its bus opens."""
    from common.errors import ConfigError
    from common.motors.protocols.mit.arm import check_bus_load

    sets = [*arm_sets("master", f"arm-{uuid.uuid4().hex[:8]}", fd=False),
            f'zenoh.listen=["tcp/127.0.0.1:{free_port()}"]', "runtime.wait_for_peer_s=2"]
    p = subprocess.run([*teleop_argv(), *side_argv("master", sets, tmp_path)],
                       capture_output=True, text=True, timeout=60)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    cfg = load_config(ROLE_CONFIGS["master"], sets)
    from common.config import joint_configs
    with pytest.raises(ConfigError) as want:
        check_bus_load([jc.can for jc in joint_configs(cfg)], 1.0 / PERIOD_S)
    assert lines[0] == f"teleop: error: {want.value}"
    assert f"{JOINTS} MIT joints at 1000 Hz" in lines[0] and "1 Mbit/s classic CAN" in lines[0]
    assert "CAN FD" in lines[0]                       # what would fit


@pytest.mark.parametrize("args, words", [
    (["--can", "odrive"], "--can mit"), (["--can", "mit", "--can-drives", "shared"], "in-side")])
def test_an_arm_over_can_needs_mit_drives_in_the_sides(args, words, tmp_path):
    r = subprocess.run([*teleop_argv(), "demo", "--joints", "2", *args, "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and words in lines[0], r.stderr
