"""What SIGINT/SIGTERM do to a process that drives a motor: never cut its exit path short.

A stop request often arrives twice: `timeout` signals its child and then its whole process group,
Ctrl-C reaches every process of the terminal's group, a supervisor repeats SIGTERM. A handler that
raises SystemExit on each of them lets the second one land inside the first one's `finally`, in
the middle of sending the disable frames or closing the log. So:

- `exit_path()` marks the code that must run whole (disable, release the bus, close the log);
  a signal that arrives inside it is logged and otherwise ignored;
- `raise_on_sigterm()` (for scripts and `teleop can check`) raises SystemExit once; repeats are
  ignored;
- `install_signal_handlers(stop)` (for loops: the sides, the simulated drives) only sets a
  `StopFlag` the loop polls; with `escalate`, a later second signal raises as above.

Process-shell code only: nothing in the control algorithms looks at signals.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from contextlib import contextmanager
from typing import Any, Iterator

log = logging.getLogger("teleop.signals")

_depth = 0        # exit paths running in this process (main thread or not)


@contextmanager
def exit_path() -> Iterator[None]:
    """Inside this block a SIGINT/SIGTERM never raises (see `closing`)."""
    global _depth
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1


def closing() -> bool:
    """True while some exit path runs: a handler must then return without raising."""
    return _depth > 0


def raise_on_sigterm() -> None:
    """Make the first SIGTERM raise SystemExit(143) in the main thread, so `finally`/`with`/atexit
    disable the motor; later ones, and any inside an `exit_path()`, are logged and ignored.

    Only installed if SIGTERM still has its default action (a process that set its own handler
    keeps it), and only from the main thread."""
    if threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        return
    raised = [False]

    def _exit(signum: int, frame: Any) -> None:
        if raised[0] or closing():
            log.warning("%s while stopping: ignored, the exit path runs to its end",
                        signal.Signals(signum).name)
            return
        raised[0] = True
        raise SystemExit(128 + signum)
    signal.signal(signal.SIGTERM, _exit)


class StopFlag:
    """Set by SIGINT/SIGTERM; a loop checks it every tick.

    A plain attribute, no lock: the signal handler sets it, and a handler can interrupt itself
    (a repeated signal), so it must not take a lock (threading.Event.set() does, and deadlocks
    when re-entered)."""

    def __init__(self) -> None:
        self.reason = ""
        self._set = False

    def set(self, reason: str) -> None:
        if not self._set:
            self.reason = reason
            self._set = True

    def __bool__(self) -> bool:
        return self._set


ESCALATE_AFTER_S = 1.0


def install_signal_handlers(stop: StopFlag, escalate: bool = True) -> None:
    """The first SIGINT/SIGTERM sets `stop` (the loop ends, then the actuator is disabled).

    With `escalate`, a second one at least `ESCALATE_AFTER_S` later raises SystemExit in the
    main thread, so a process stuck outside its loop still unwinds through its `finally` and
    disables its motor. A repeat within that time is the same request delivered twice and is
    ignored. It raises once at most, and never inside an exit path, which runs whole."""
    first = [0.0]
    raised = [False]

    def handler(signum: int, frame: Any) -> None:
        now = time.monotonic()
        if stop:
            if (escalate and now - first[0] >= ESCALATE_AFTER_S and not raised[0]
                    and not closing()):
                raised[0] = True
                raise SystemExit(128 + signum)
            return
        first[0] = now
        stop.set(signal.Signals(signum).name)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
