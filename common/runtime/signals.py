"""What SIGINT/SIGTERM do to a process that drives a motor: never cut its exit path short.

A stop request often arrives twice: `timeout` signals its child and then its whole process group,
Ctrl-C reaches every process of the terminal's group, a supervisor repeats SIGTERM. A handler that
raises SystemExit on each of them lets the second one land inside the first one's `finally`, in
the middle of sending the disable frames or closing the log. So:

- `exit_path()` marks the code that must run whole (disable, release the bus, close the log);
  a signal that arrives inside it is logged and otherwise ignored;
- `raise_on_sigterm()` (for scripts and `teleop can check`) raises SystemExit once; repeats are
  ignored.

Process-shell code only: nothing in the control algorithms looks at signals.
"""

from __future__ import annotations

import logging
import signal
import threading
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
