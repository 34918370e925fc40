"""What a running side says on stderr: each event as it happens and, on a terminal, one status
line a second.

The loop hands raw values (an event's kind, detail and time; a `Status` of numbers) to a bounded
queue and goes on; a daemon thread formats and writes them. A terminal that scrolls slowly or a
pipe nobody reads cannot stall a tick: what does not fit the queue is dropped and counted.

Which lines (`teleop master -h`, README "Commands"):
- events: every event of the side's log (`common.log.events`) but errors, which the run's exit
  line says; with `quiet`, only warnings and safe-mode entries (the events of level WARNING);
- status: `auto` on a terminal only (journald and a pipe get none), `always` on any stream (one
  line a second there, not redrawn), `never`; `quiet` turns it off.
"""

from __future__ import annotations

import math
import queue
import threading
from typing import Any, NamedTuple, TextIO

from common.log.events import EVENT_LEVELS, INFO, WARNING, event_text

STATUS_MODES = ("auto", "always", "never")
QUEUE_SIZE = 256            # a second of events at most comes in bursts of a few; status 1/s
CLEAR = "\r\x1b[K"          # carriage return, erase to the end of the line (VT100)
_STOP = object()


class Status(NamedTuple):
    """One status line's numbers, as the loop has them once a second."""
    phase: str               # common.control.side.PHASES
    gain: float              # coupling gain, 0 uncoupled .. 1 coupled
    remote_age_s: float      # age of the remote sample this tick used (NaN: none)
    loss: float              # the link's loss fraction since open
    overruns: int            # deadlines the loop missed since start
    torque_share: float      # peak |command| over the last second / its limit
    temperature_c: float     # the drive's temperature (NaN: the actuator reports none)


def status_text(role: str, s: Status) -> str:
    parts = [f"{role}: {s.phase}", f"gain {s.gain:.2f}",
             "remote age " + (f"{s.remote_age_s * 1e3:.1f} ms" if math.isfinite(s.remote_age_s)
                              else "-"),
             f"loss {s.loss * 100:.1f} %", f"overruns {s.overruns}",
             f"torque {s.torque_share * 100:.0f} % of limit"]
    if math.isfinite(s.temperature_c):
        parts.append(f"drive {s.temperature_c:.0f} °C")
    return " | ".join(parts)


def torque_limit(cfg: Any) -> float:
    """The command's limit in force units: the law's saturation, and a motor's own clamp."""
    u = cfg.bilateral.u_max
    if cfg.actuator.kind != "sim":
        u = min(u, cfg.can.max_torque_nm / cfg.can.torque_nm_per_unit)
    return u


def drive_temperature(act: Any) -> float:
    """The hottest drive's last reported temperature (°C; NaN where none reports one): a CAN
    driver's `temperature_c`, an arm's joints' (read from the loop once a second)."""
    temps = [getattr(a, "temperature_c", math.nan) for a in [act, *getattr(act, "joints", ())]]
    temps = [t for t in temps if isinstance(t, float) and math.isfinite(t)]
    return max(temps) if temps else math.nan


def status_on(mode: str, stream: Any, quiet: bool) -> bool:
    if mode not in STATUS_MODES:
        raise ValueError(f"status mode {mode!r} is not one of {', '.join(STATUS_MODES)}")
    if quiet or mode == "never":
        return False
    return mode == "always" or bool(getattr(stream, "isatty", lambda: False)())


class Console:
    """A side's stderr while it runs; `event` and `status` never block and never format."""

    def __init__(self, role: str, stream: TextIO, status: str = "auto", quiet: bool = False,
                 queue_size: int = QUEUE_SIZE):
        self.role, self.stream = role, stream
        self.min_level = WARNING if quiet else INFO
        self.status_on = status_on(status, stream, quiet)
        self.redraw = self.status_on and bool(getattr(stream, "isatty", lambda: False)())
        self.dropped = 0
        self._shown = False                 # a status line is on the terminal, unended
        self._q: queue.Queue = queue.Queue(queue_size)
        self._thread = threading.Thread(target=self._drain, name=f"{role}-console", daemon=True)
        self._thread.start()

    def event(self, kind: str, detail: str = "", t_s: float = math.nan) -> None:
        if kind != "error" and EVENT_LEVELS.get(kind, INFO) >= self.min_level:
            self._put((kind, detail, t_s))

    def status(self, s: Status) -> None:
        if self.status_on:
            self._put(s)

    def _put(self, item: Any) -> None:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def close(self, timeout_s: float = 1.0) -> None:
        """Write what is queued, end a status line, stop the thread (bounded by `timeout_s`)."""
        try:
            self._q.put(_STOP, timeout=timeout_s)
        except queue.Full:
            return
        self._thread.join(timeout_s)

    def _drain(self) -> None:
        while (item := self._q.get()) is not _STOP:
            try:
                self._write(item)
            except (OSError, ValueError):     # stderr closed or gone: nothing left to tell
                return
        if self._shown:
            self._emit(CLEAR)

    def _write(self, item: Any) -> None:
        if isinstance(item, Status):
            line = status_text(self.role, item)
            if self.redraw:
                self._emit(CLEAR + line)
                self._shown = True
            else:
                self._emit(line + "\n")
            return
        kind, detail, t_s = item
        line = f"{self.role}: {event_text(kind, detail, t_s)}\n"
        self._emit((CLEAR if self._shown else "") + line)
        self._shown = False

    def _emit(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()
