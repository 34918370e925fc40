"""Failures of real `teleop master` / `teleop slave` processes over Zenoh on loopback.

(a) the slave is SIGKILLed mid-run: the master goes to safe mode within link.timeout_ms (+ the
    tolerance below) of the slave's last message, logs the loss, and still stops cleanly on
    SIGTERM; the slave's partial log reads back and lost at most its last second;
(b) a peer that never comes: exit 2 and one line naming the session and the endpoints;
(c) SIGINT / SIGTERM mid-run: both exit 0 with complete logs and the actuator disabled;
(d) the demo's pair: a master whose port was taken before it bound it starts again on another,
    and a side that fails ends the pair with its own line.
"""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest

from common.log.mcaplog import read_log
from runtime_support import Sides, events, free_port, wait_for_event

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]

TIMEOUT_MS = 50.0            # link.timeout_ms (the default, set explicitly)
SAFE_TOLERANCE_MS = 20.0     # the brief's allowance over timeout_ms
KILL_AT_S = 2.0              # experiment time (about) at which the slave is killed
FLUSH_LOSS_S = 1.0           # a killed writer may lose at most this much


@pytest.fixture
def sides(tmp_path):
    s = Sides(tmp_path)
    yield s
    s.cleanup()


def pair_sets(port: int, session: str, duration_s: float) -> tuple[list[str], list[str]]:
    ep = f'"tcp/127.0.0.1:{port}"'
    common = [f"link.session={session}", f"link.timeout_ms={TIMEOUT_MS}",
              f"runtime.duration_s={duration_s}", "runtime.wait_for_peer_s=20"]
    return [*common, f"zenoh.listen=[{ep}]"], [*common, f"zenoh.connect=[{ep}]"]


def is_coupled(e: dict) -> bool:
    return e["kind"] == "coupled"


def test_slave_killed_master_goes_safe_then_stops_cleanly(sides):
    m_sets, s_sets = pair_sets(free_port(), "kill-test", 10.0)
    sides.start("master", *m_sets)
    slave = sides.start("slave", *s_sets)
    wait_for_event(sides, "slave", "slave", is_coupled, 20)
    time.sleep(KILL_AT_S)
    kill_ns = time.monotonic_ns()
    slave.send_signal(signal.SIGKILL)
    assert sides.wait("slave", 10) == -signal.SIGKILL
    wait_for_event(sides, "master", "master", lambda e: e["kind"] == "safe", 10)
    sides.procs["master"].send_signal(signal.SIGTERM)
    assert sides.wait("master", 10) == 0, sides.stderr("master")

    m = read_log(sides.log("master"))
    assert m.complete
    kinds = [(e["kind"], e["detail"]) for e in events(m, "master")]
    assert ("safe", "link lost: safe mode") in kinds
    assert kinds[-1][0] == "disabled" and ("stop", "signal SIGTERM") in kinds
    a = m.arrays("/master/tick")
    t, seq, age, phase = a["log_time_ns"], a["remote_seq"], a["remote_age_s"], a["phase"]
    assert (phase == 2).any(), "the master never coupled"
    last = seq.max()
    arrived = np.flatnonzero(seq == last)[0]          # the tick that first used the last packet
    safe_idx = np.flatnonzero((phase == 3) & (np.arange(len(t)) > arrived))
    assert len(safe_idx), "no safe tick after the last slave message"
    first_safe = safe_idx[0]
    to_safe_ms = (t[first_safe] - t[arrived]) * 1e-6
    print(json.dumps({"master_safe_after_last_slave_message_ms": to_safe_ms}))  # docs/safety.md
    assert to_safe_ms <= TIMEOUT_MS + SAFE_TOLERANCE_MS, to_safe_ms
    # on the first tick whose data is older than the timeout, not later, and not before
    assert age[first_safe] * 1e3 > TIMEOUT_MS >= age[first_safe - 1] * 1e3
    assert np.isin(phase[arrived:first_safe], (1, 2)).all()
    # the master stays safe (no stale coupling) until it stops
    assert (phase[first_safe:] == 3).all()

    s = read_log(sides.log("slave"))
    assert not s.complete
    st = s.arrays("/slave/tick")
    assert (st["phase"] == 2).any()
    lost_s = (kill_ns - s.monotonic_ns(st["log_time_ns"][-1])) * 1e-9
    assert 0.0 <= lost_s <= FLUSH_LOSS_S, lost_s
    # what the slave logged is what the master received, up to its last flush
    assert st["tx_seq"][-1] <= last
    assert st["t_s"][-1] >= KILL_AT_S - FLUSH_LOSS_S


def test_peer_that_never_comes_is_one_line_exit_2(sides):
    port = free_port()
    p = sides.start("master", "link.session=nobody-home", "runtime.wait_for_peer_s=2",
                    f'zenoh.listen=["tcp/127.0.0.1:{port}"]')
    assert sides.wait("master", 20) == 2
    err = sides.stderr("master")
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("teleop: error:")]
    assert len(lines) == 1, err
    assert "'nobody-home'" in lines[0] and f"tcp/127.0.0.1:{port}" in lines[0]
    assert "runtime.wait_for_peer_s = 2" in lines[0]
    log = read_log(sides.log("master"))
    assert log.complete and p.returncode == 2
    # nobody authenticated: the actuator was never opened, no tick ran (docs/safety.md, Start)
    assert [e["kind"] for e in events(log, "master")] == ["waiting", "error"]
    assert not log.messages.get("/master/tick")


def test_a_can_bus_that_does_not_open_is_named_before_the_wait_for_the_peer(sides):
    """The motor is opened only once the peer is authenticated, but a missing CAN channel is
    found at start: one line naming the bus, exit 3 (motor fault), long before
    runtime.wait_for_peer_s, with no peer at all."""
    port = free_port()
    sides.start("slave", "link.session=no-bus", "runtime.wait_for_peer_s=60",
                f'zenoh.listen=["tcp/127.0.0.1:{port}"]', 'actuator.kind="mit"',
                'can.interface="socketcan"', 'can.channel="teleopnosuch0"')
    assert sides.wait("slave", 30) == 3
    err = sides.stderr("slave")
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("teleop:")]
    assert len(lines) == 1 and "socketcan:teleopnosuch0" in lines[0], err
    assert "cannot be opened" in lines[0]


@pytest.mark.parametrize("sig_master,sig_slave", [(signal.SIGINT, signal.SIGTERM)])
def test_signals_mid_run_stop_both_cleanly(sides, sig_master, sig_slave):
    m_sets, s_sets = pair_sets(free_port(), "signal-test", 10.0)
    sides.start("master", *m_sets)
    sides.start("slave", *s_sets)
    for role in ("master", "slave"):
        wait_for_event(sides, role, role, is_coupled, 20)
    time.sleep(1.0)
    sides.procs["master"].send_signal(sig_master)
    sides.procs["slave"].send_signal(sig_slave)
    assert sides.wait("master", 10) == 0, sides.stderr("master")
    assert sides.wait("slave", 10) == 0, sides.stderr("slave")
    for role, sig in (("master", sig_master), ("slave", sig_slave)):
        log = read_log(sides.log(role))
        assert log.complete
        evs = events(log, role)
        assert evs[-1]["kind"] == "disabled"
        stop = [e for e in evs if e["kind"] == "stop"]
        assert len(stop) == 1
        assert stop[0]["detail"] in (f"signal {sig.name}", "the other side stopped")
        assert 1.0 <= stop[0]["t_s"] < 10.0
        # stopping together is not a link loss (a loaded machine may flap earlier; not here)
        t_stop = stop[0]["t_s"]
        assert not [e for e in evs if e["kind"] == "safe" and e["t_s"] >= t_stop]
        a = log.arrays(f"/{role}/tick")
        assert not (a["phase"][a["t_s"] >= t_stop] == 3).any()
        summary = json.loads((sides.tmp / f"{role}-summary.json").read_text())
        assert summary["actuator_disabled"] is True
        assert json.loads(log.metadata["summary"]["json"])["actuator_disabled"] is True
    assert os.path.getsize(sides.log("master")) > 0


def _held_port():
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s


def test_a_demo_pair_whose_port_was_taken_starts_again_on_another(tmp_path, monkeypatch):
    # the port the master is to listen on is taken between choosing it and binding it
    import sim.commands.demo as demo
    from common.config import load_config
    with _held_port() as held:
        ports = iter([held.getsockname()[1], free_port()])
        monkeypatch.setattr(demo, "free_port", lambda: next(ports))
        cfg = load_config(overrides=["runtime.duration_s=2"])
        pair = demo.run_pair(cfg, ["runtime.duration_s=2"], None, tmp_path, None)
    for role in ("master", "slave"):
        lp = pair["summaries"][role]["loop"]
        assert lp["ticks"] + lp["overruns"] >= 1900, lp      # the 2 s ran, ticked or missed
        assert read_log(pair["logs"][role]).arrays(f"/{role}/tick")["t_s"].max() > 1.9


def test_a_side_that_fails_ends_the_demo_pair_with_its_own_error(tmp_path, monkeypatch):
    # every try's port taken: the master fails at once, and the pair ends with the master's own
    # line (not after the run's whole time budget with the slave still waiting for it)
    import sim.commands.demo as demo
    from common.config import load_config
    from common.errors import TeleopError
    with _held_port() as held:
        monkeypatch.setattr(demo, "free_port", lambda: held.getsockname()[1])
        cfg = load_config(overrides=["runtime.duration_s=30"])
        with pytest.raises(TeleopError) as err:
            demo.run_pair(cfg, ["runtime.duration_s=30"], None, tmp_path, None)
    msg = str(err.value)
    assert "the master process failed" in msg and "Address already in use" in msg, msg
