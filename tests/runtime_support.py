"""Helpers for tests that run `teleop master` / `teleop slave` as real processes."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path
from typing import Callable

from common.errors import LogError
from common.log.mcaplog import read_log

from conftest import teleop_cmd
from sim.drives.pair import kill_group
from transport.ports import free_port  # noqa: F401  (the tests take it from here)

POLL_S = 0.1


class Sides:
    """Started teleop processes; `cleanup` kills whatever is still running (test teardown)."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs: dict[str, subprocess.Popen] = {}
        self._files: list = []

    def start(self, role: str, *sets: str, name: str | None = None,
              config: Path | None = None) -> subprocess.Popen:
        name = name or role
        err = open(self.tmp / f"{name}.stderr.txt", "w")
        self._files.append(err)
        argv = [*teleop_cmd(), role, *(["--config", str(config)] if config else []),
                *sum((["--set", s] for s in sets), []), "--log", str(self.log(name)), "--summary", str(self.tmp / f"{name}-summary.json")]
        p = subprocess.Popen(argv, stdout=err, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             start_new_session=True)
        self.procs[name] = p
        return p

    def log(self, name: str) -> Path:
        return self.tmp / f"{name}.mcap"

    def stderr(self, name: str) -> str:
        return (self.tmp / f"{name}.stderr.txt").read_text()

    def wait(self, name: str, timeout_s: float) -> int:
        try:
            return self.procs[name].wait(timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{name} did not exit within {timeout_s} s; stderr: "
                                 f"{self.stderr(name)[-500:]}") from None

    def cleanup(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                kill_group(p)
        for f in self._files:
            f.close()


def wait_for_event(sides: Sides, name: str, role: str, pred: Callable[[dict], bool],
                   timeout_s: float) -> dict:
    """Poll a running process's MCAP log until an event matching `pred` is on disk."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        p = sides.procs[name]
        if sides.log(name).exists():
            try:
                evs = read_log(sides.log(name), topics=[f"/{role}/events"]).messages.get(
                    f"/{role}/events", [])
            except LogError:
                evs = []
            for _, e in evs:
                if pred(e):
                    return e
        if p.poll() is not None:
            raise AssertionError(f"{name} exited ({p.returncode}) before the event; stderr: "
                                 f"{sides.stderr(name)[-500:]}")
        time.sleep(POLL_S)
    raise AssertionError(f"no such event in {name}'s log within {timeout_s} s")


def events(log, role: str) -> list[dict]:
    return [e for _, e in log.messages.get(f"/{role}/events", [])]
