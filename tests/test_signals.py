"""A repeated SIGTERM never cuts an exit path short (common.runtime.signals), in a real subprocess: the
first one unwinds, the ones that arrive while the motor is being disabled are ignored."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]
ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent("""
    import sys, time
    from common.runtime.signals import exit_path, raise_on_sigterm
    from common.runtime.signals import StopFlag, install_signal_handlers, ESCALATE_AFTER_S
    mode = sys.argv[1]
    stop = StopFlag()
    if mode == "script":
        raise_on_sigterm()
    else:
        install_signal_handlers(stop)
    try:
        print("ready", flush=True)       # inside the try: a signal from now on unwinds through it
        end = time.monotonic() + 20
        while time.monotonic() < end:
            time.sleep(0.01)
            if mode == "runtime-stuck" and stop:
                continue              # stuck outside the loop: only the escalation gets it out
            if stop:
                break
    finally:
        with exit_path():
            print("closing", flush=True)
            t = time.monotonic() + 2.0          # a slow disable: more signals land here
            while time.monotonic() < t:
                time.sleep(0.01)
            print("closed", flush=True)
""")


def _run(mode: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", SCRIPT, mode], cwd=ROOT, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.stdout.readline().strip() == "ready"
    return p


def _signal_during_close(p: subprocess.Popen, repeats: int) -> tuple[int, str, str]:
    assert p.stdout.readline().strip() == "closing"
    for _ in range(repeats):
        p.send_signal(signal.SIGTERM)
        time.sleep(0.3)              # past the runtime's ESCALATE_AFTER_S by the end
    out, err = p.communicate(timeout=20)
    return p.returncode, out, err


def test_sigterm_twice_in_a_script_still_runs_the_exit_path_to_its_end():
    p = _run("script")
    p.send_signal(signal.SIGTERM)
    p.send_signal(signal.SIGTERM)                # the double delivery `timeout` makes
    rc, out, err = _signal_during_close(p, 5)
    assert "closed" in out, err
    assert rc == 143
    assert "SIGTERM while stopping: ignored" in err


@pytest.mark.parametrize("mode", ["runtime", "runtime-stuck"])
def test_the_runtime_handler_stops_then_escalates_once_and_never_inside_the_exit_path(mode):
    p = _run(mode)
    p.send_signal(signal.SIGTERM)                # sets the stop flag
    if mode == "runtime-stuck":
        time.sleep(1.3)                          # > ESCALATE_AFTER_S: the second one raises
        p.send_signal(signal.SIGTERM)
    rc, out, err = _signal_during_close(p, 6)    # 1.8 s of repeats while closing
    assert "closed" in out, err
    assert rc == (143 if mode == "runtime-stuck" else 0), err
