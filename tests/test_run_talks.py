"""A running side says what happens on stderr: its events as they happen, in order, and on a
terminal one status line a second (common/runtime/console.py).

A real pair over Zenoh on loopback: the master's stderr is a pseudo-terminal (os.openpty), the
slave's a pipe to a file. The slave is stopped (SIGSTOP) for 0.4 s once coupled, so the master
goes to safe mode and recovers; the status line is on the master's terminal and not in the
slave's file.
"""

from __future__ import annotations

import io
import os
import re
import select
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from common.runtime.console import CLEAR, Console, Status
from conftest import teleop_cmd
from runtime_support import free_port
from sim.drives.pair import kill_group

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]

STATUS = re.compile(r"master: (waiting|ramp|coupled|safe) \| gain \d\.\d\d \| remote age ")


class PtyReader:
    """What a child writes to the terminal `fd`, read by a thread until the child closes it."""

    def __init__(self, fd: int):
        self.fd, self.chunks = fd, []
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.fd], [], [], 0.2)
            if not ready:
                continue
            try:
                data = os.read(self.fd, 4096)
            except OSError:            # EIO: the child's end is closed
                return
            if not data:
                return
            self.chunks.append(data)

    def text(self) -> str:
        return b"".join(self.chunks).decode(errors="replace")


def in_order(lines: list[str], wanted: list[str]) -> list[str]:
    """The lines matching each of `wanted` (prefixes) in turn; fails naming the first missing."""
    got, i = [], 0
    for w in wanted:
        while i < len(lines) and not lines[i].startswith(w):
            i += 1
        assert i < len(lines), f"no {w!r} after {got[-1:]!r} in:\n" + "\n".join(lines)
        got.append(lines[i])
        i += 1
    return got


def wait_for(pred, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


def test_a_pair_says_each_event_in_order_and_the_status_line_only_on_a_terminal(tmp_path):
    port = free_port()
    ep = f'"tcp/127.0.0.1:{port}"'
    common = ["link.session=talks", "runtime.duration_s=3", "runtime.wait_for_peer_s=30",
              "link.timeout_ms=50"]
    argv = {"master": [*sum((["--set", s] for s in [*common, f"zenoh.listen=[{ep}]"]), [])],
            "slave": [*sum((["--set", s] for s in [*common, f"zenoh.connect=[{ep}]"]), [])]}
    procs: list[subprocess.Popen] = []
    primary, secondary = os.openpty()
    slave_err = open(tmp_path / "slave.stderr.txt", "w")
    try:
        master = subprocess.Popen(
            [*teleop_cmd(), "master", *argv["master"], "--log", str(tmp_path / "m.mcap")],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=secondary,
            start_new_session=True)
        procs.append(master)
        os.close(secondary)
        tty = PtyReader(primary)
        slave = subprocess.Popen(
            [*teleop_cmd(), "slave", *argv["slave"], "--log", str(tmp_path / "s.mcap")],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=slave_err,
            start_new_session=True)
        procs.append(slave)
        wait_for(lambda: "master: coupled" in tty.text(), 60,
                 f"the master never said coupled: {tty.text()[-800:]!r}")
        slave.send_signal(signal.SIGSTOP)
        time.sleep(0.4)                     # 8 link timeouts: the master goes safe
        slave.send_signal(signal.SIGCONT)
        assert slave.wait(60) == 0, (tmp_path / "slave.stderr.txt").read_text()[-800:]
        assert master.wait(60) == 0, tty.text()[-1500:]
        tty.thread.join(10)
    finally:
        for p in procs:
            if p.poll() is None:
                os.kill(p.pid, signal.SIGCONT)
                kill_group(p)
        slave_err.close()
        os.close(primary)

    shown = tty.text()
    # the terminal gets the status line, redrawn in place, and each event on a line of its own
    assert STATUS.search(shown), shown
    assert CLEAR in shown
    lines = [ln.split(CLEAR)[-1].strip() for ln in shown.replace("\r\n", "\n").split("\n")]
    lines = [ln for ln in lines if ln and not STATUS.match(ln)]
    got = in_order(lines, [
        "master: waiting: for the other side (session 'talks')",
        "master: peer authenticated:",
        "master: ramp: peer heard",
        "master: coupled",
        "master: safe: link lost",
        "master: ramp: link back",
        "master: coupled",
        "master: stop:",
        "master: disabled:",
        "master: stopped",                  # the summary, after the events
    ])
    assert f"listening on tcp/127.0.0.1:{port}" in got[0]

    err = (tmp_path / "slave.stderr.txt").read_text()
    assert "Traceback" not in err
    # a pipe: the events, no status line and no terminal control characters
    assert " | gain " not in err and "\r" not in err and "\x1b" not in err, err
    got = in_order(err.splitlines(), [
        "slave: waiting:", "slave: peer authenticated:", "slave: ramp: peer heard",
        "slave: coupled", "slave: stop:", "slave: disabled:", "slave: stopped"])
    assert f"connecting to tcp/127.0.0.1:{port}" in got[0]


class Blocked(io.StringIO):
    """A stream whose writes wait until `go` is set: a terminal nobody scrolls."""

    def __init__(self):
        super().__init__()
        self.go = threading.Event()

    def write(self, s: str) -> int:
        self.go.wait(10)
        return super().write(s)

    def isatty(self) -> bool:
        return True


def test_a_stalled_stream_never_blocks_the_caller_and_what_is_lost_is_counted():
    stream = Blocked()
    con = Console("master", stream, status="auto", queue_size=8)
    assert con.status_on and con.redraw
    for i in range(50):          # returns at once although nothing can be written
        con.event("coupled", f"#{i}")
        con.status(Status("coupled", 1.0, 0.001, 0.0, 0, 0.5, 40.0))
    assert con.dropped >= 100 - 8 - 1
    stream.go.set()
    con.close(5)
    text = stream.getvalue()
    assert "master: coupled: #0\n" in text
    assert "drive 40 °C" in text and "torque 50 % of limit" in text


@pytest.mark.parametrize("mode, quiet, tty, status_shown", [
    ("auto", False, False, False), ("auto", False, True, True), ("always", False, False, True),
    ("never", False, True, False), ("always", True, True, False)])
def test_which_lines_each_flag_gives(mode, quiet, tty, status_shown):
    stream = Blocked()
    stream.go.set()
    stream.isatty = lambda: tty
    con = Console("slave", stream, status=mode, quiet=quiet)
    con.event("coupled")
    con.event("safe", "link lost: safe mode", 1.5)
    con.event("error", "slave: motor fault: ...")        # the exit line says it, once
    con.status(Status("safe", 0.0, float("nan"), 0.01, 2, 0.0, float("nan")))
    con.close(5)
    text = stream.getvalue()
    assert ("slave: coupled\n" in text) is not quiet
    assert "slave: safe: link lost: safe mode (experiment t = 1.500 s)\n" in text
    assert "motor fault" not in text
    assert ("slave: safe | gain 0.00 | remote age - | loss 1.0 %" in text) is status_shown
    assert "°C" not in text
    # redrawn in place on a terminal only; a pipe's status lines end with a newline
    assert (CLEAR in text) is (status_shown and tty)


def test_a_motor_on_table_ii_gains_far_from_its_inertia_is_warned_at_start(tmp_path):
    """deploy/master-can-dm4310.toml with its derived gains switched off: the warning comes
    before the wait for the peer, in the log and on stderr (a virtual bus: the motor is never
    opened, since no peer comes)."""
    from common.log.mcaplog import read_log
    dm = Path(__file__).resolve().parents[1] / "deploy" / "master-can-dm4310.toml"
    # no drive on the bus to read: its registers unread, said once (its own warning)
    sets = ['gains.derive="table2"', 'can.interface="virtual"', 'can.channel="gains-warn"',
            "can.registers_readable=false", "runtime.wait_for_peer_s=1", "link.session=gains-warn",
            f'zenoh.listen=["tcp/127.0.0.1:{free_port()}"]']
    r = subprocess.run([*teleop_cmd(), "master", "--config", str(dm),
                        *sum((["--set", s] for s in sets), []), "--log", str(tmp_path / "m.mcap")],
                       capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.splitlines()
    got = in_order(lines, ["master: warning: motor 0x01 (dm-j4310): its registers are not read",
                           "master: warning: gains: Table II's gains", "master: waiting:",
                           "teleop: error:"])
    assert '--set gains.derive="identified"' in got[1] and "0.0018 kg·m²" in got[1]
    kinds = [e["kind"] for _, e in read_log(tmp_path / "m.mcap").messages["/master/events"]]
    assert kinds == ["warning", "warning", "waiting", "error"], kinds


def test_the_motor_sides_register_check_reports_through_the_hook():
    """`check_actuator(..., report=)` is how a motor's start check (the drive's registers) puts
    its event on the side's stream; the console says it as any other. A simulated DM-J4310 set
    up as the config says, on a virtual bus."""
    from common import actuator
    from common.config import load_config
    from sim.drives.host import make_sim_can_motor
    cfg = load_config(None, ['actuator.kind="mit"', 'can.channel="talks-regs"',
                             'can.sim.registers="config"', "can.t_max_nm=4", "can.v_max_rad_s=10"])
    said = []
    with make_sim_can_motor("mit", cfg):
        actuator.check_actuator("mit", cfg, "slave", report=lambda *e: said.append(e))
    assert said == [("registers checked", "slave (virtual:talks-regs, motor_id 1): as configured")]
    stream = Blocked()
    stream.go.set()
    con = Console("slave", stream, status="never")
    con.event(*said[0])
    con.close(5)
    assert stream.getvalue() == f"slave: registers checked: {said[0][1]}\n"
