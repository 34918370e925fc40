"""`teleop can identify` asks for Enter before its first motion (`--yes` skips it) and shows a
progress line while it runs: redrawn on a terminal (a pty here), none on a pipe. Each run is a
real process of its own, the simulated drive in it on a python-can virtual bus; its stdout
ends with how many frames the drive received (0: nothing reached the motor)."""

from __future__ import annotations

import os
import pty
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]

ROOT = Path(__file__).resolve().parents[1]
CHILD = """
import sys
from common.cli.main import main
from common.config import load_config
from sim.drives.host import make_sim_can_motor
cfg = load_config(None, ['can.channel="idp"', "can.sim.inertia_kg_m2=0.0018",
                         "can.sim.damping_nm_s_rad=0.01", "can.sim.coulomb_nm=0.02",
                         "can.sim.timeout_s=0.5"])
with make_sim_can_motor("mit", cfg) as d:
    rc = main(["can", "identify", "--channel", "idp", "--protocol", "mit", "--duration-s", "1",
               "--max-angle-deg", "60", "--max-speed-rad-s", "2",
               "--set", "can.watchdog_timeout_s=0.3", "--set", "can.reply_timeout_s=0.05",
               "--set", "can.max_missed_replies=200", *sys.argv[1:]])
print(f"drive received {d.received}", flush=True)
sys.exit(rc)
"""
PROMPT = b"press Enter to start"
PROGRESS = "identify: "


def child(*args: str) -> list[str]:
    return [sys.executable, "-c", CHILD, *args]


def on_a_pty(*args: str, timeout_s: float = 60.0) -> tuple[int, bytes, str]:
    """Run the child with stdin and stderr on a pty; Enter once it prompts. (exit code, what
    the terminal showed, stdout)."""
    master, slave = pty.openpty()
    p = subprocess.Popen(child(*args), stdin=slave, stderr=slave, stdout=subprocess.PIPE,
                         cwd=ROOT, start_new_session=True)
    os.close(slave)
    shown, answered = b"", False
    end = time.monotonic() + timeout_s
    try:
        while time.monotonic() < end:
            ready, _, _ = select.select([master], [], [], 0.1)
            if ready:
                try:
                    chunk = os.read(master, 4096)
                except OSError:               # EIO: the child closed the terminal
                    break
                if not chunk:
                    break
                shown += chunk
            if not answered and PROMPT in shown:
                os.write(master, b"\n")
                answered = True
            if not ready and p.poll() is not None:
                break
        out = p.communicate(timeout=10)[0].decode()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5)
        os.close(master)
    return p.returncode, shown, out


def test_on_a_terminal_it_asks_then_shows_a_redrawn_progress_line():
    rc, shown, out = on_a_pty()
    text = shown.decode(errors="replace")
    assert rc in (0, 1), text + out              # 1: a loaded host's stall left no fit
    assert "identify will move MIT motor motor_id 1 on virtual:idp" in text
    before = text[:text.index("press Enter")]
    assert PROGRESS not in before.replace("identify will move", "")   # nothing ran before Enter
    lines = [seg for seg in text.split("\r\x1b[K") if seg.startswith(PROGRESS)]
    assert len(lines) >= 3, text                  # redrawn, 5 a second, over ~4 s
    assert any("main pass" in seg for seg in lines) and "N·m" in lines[0]
    assert "[identified]" in out or "identify: no fit" in out or "identify stopped" in out
    assert int(out.rsplit("drive received ", 1)[1]) > 100     # it moved the motor


def test_on_a_pipe_no_progress_line_and_without_enter_nothing_moves():
    yes = subprocess.run(child("--yes"), stdin=subprocess.DEVNULL, capture_output=True,
                         text=True, cwd=ROOT, timeout=60)
    assert yes.returncode in (0, 1), yes.stderr
    assert PROGRESS not in yes.stderr and "press Enter" not in yes.stderr
    assert int(yes.stdout.rsplit("drive received ", 1)[1]) > 100
    # no Enter to read (stdin closed): refused, one line, no frame to the drive
    no = subprocess.run(child(), stdin=subprocess.DEVNULL, capture_output=True, text=True,
                        cwd=ROOT, timeout=60)
    assert no.returncode == 2
    err = no.stderr.strip().splitlines()
    assert "press Enter to start" in err[0] and len(err) == 2, no.stderr
    assert err[1].startswith("teleop: error: no Enter on stdin") and "--yes" in err[1]
    assert no.stdout.strip().endswith("drive received 0")
