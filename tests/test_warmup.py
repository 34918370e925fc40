"""The loop warms up at its rate before the enable, so a slow first tick is not a motor fault,
and the watchdogs stay armed from the enable on: `teleop master`'s side (`run_side`) with the
shipped DM-J4310 file on a simulated drive (python-can virtual bus, in this process) and an
in-process link whose other end only says hello (the master authenticates it, enables its
motor and ticks in WAITING). One call of the side's step is made to stall, well past the host
watchdog: the first call of all (the warm-up's, before the enable) does not trip it; one after
the enable does, as a stalled host must.

The stall and the watchdog are far apart (1.2 s against 0.4 s): a loaded host's own stalls
(tens of ms) change neither outcome."""

from __future__ import annotations

import threading
import time
import uuid
from pathlib import Path

import pytest

import common.runtime.shell as shell
from common.config import load_config
from common.runtime.signals import StopFlag
from master_side.role import MASTER
from sim.drives.host import make_sim_can_motor
from transport.link import InProcessLink

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]

DM = Path(__file__).resolve().parents[1] / "deploy" / "master-can-dm4310.toml"
WATCHDOG_S = 0.4
STALL_S = 1.2
RUN_S = 2.5          # from the start to the stop: the stall, then a second of ticks


def run_master(tmp_path, monkeypatch, stall_on) -> tuple[dict, object]:
    """Run the master until RUN_S, its step stalling once, at the first call for which
    `stall_on(call number, drive enabled)` holds; (summary, the drive)."""
    ch = "warm-" + uuid.uuid4().hex[:8]
    cfg = load_config(DM, [
        'can.interface="virtual"', f'can.channel="{ch}"', 'can.sim.registers="config"',
        f"can.watchdog_timeout_s={WATCHDOG_S}", "can.drive_timeout_ms=0", "can.sim.timeout_s=0",
        "can.reply_timeout_s=0.05", "can.max_missed_replies=200",
        f'link.session="{ch}"', "runtime.wait_for_peer_s=30", f'runtime.log_dir="{tmp_path}"',
        "runtime.rt_priority=0", "runtime.lock_memory=false"])
    drive = make_sim_can_motor("mit", cfg).start()
    calls, stalled = [0], []
    real = shell.SideLoop.core_step         # the crate's tick: the side's step in it

    def stalling_step(*a):
        calls[0] += 1
        if not stalled and stall_on(calls[0], drive.is_enabled()):
            stalled.append((calls[0], drive.is_enabled()))
            time.sleep(STALL_S)
        return real(*a)

    monkeypatch.setattr(shell.SideLoop, "core_step", stalling_step)
    done = threading.Event()

    def hello_peer():
        with InProcessLink(cfg, "slave") as link:
            while not done.wait(0.01):
                link.handshake()

    stop = StopFlag()
    peer = threading.Thread(target=hello_peer, daemon=True)
    timer = threading.Timer(RUN_S, stop.set, ("test",))
    peer.start()
    timer.start()
    try:
        summary = shell.run_side(MASTER, cfg, lambda c, r: InProcessLink(c, r), stop=stop,
                                 quiet=True, status="never")
    finally:
        timer.cancel()
        done.set()
        peer.join(5)
        drive.stop()
    assert stalled, "the step never stalled"
    summary["stalled"] = stalled[0]
    return summary, drive


def test_a_slow_first_tick_before_the_enable_is_no_fault(tmp_path, monkeypatch):
    summary, drive = run_master(tmp_path, monkeypatch, lambda n, enabled: n == 1)
    assert summary["stalled"] == (1, False)             # the first tick came before the enable
    assert summary["fault"] == "" and summary["stop_reason"] == "signal test", summary
    assert summary["actuator"]["sent"] > 100            # it commanded the drive after it


def test_a_stall_after_the_enable_trips_the_host_watchdog(tmp_path, monkeypatch):
    summary, drive = run_master(tmp_path, monkeypatch, lambda n, enabled: enabled and n > 20)
    assert summary["stalled"][1] is True
    assert "no command for" in summary["fault"] and \
        f"watchdog_timeout_s {WATCHDOG_S:g}" in summary["fault"], summary
    assert not drive.is_enabled()                       # the safe stop disabled it
