"""Simulated drives as a python-can interface, `can.interface = "teleop_sim"`: the bus of a
channel *is* the drives registered on it (`register`), answered in the sending thread.

`send(frame)` runs the drives' step on the frame at once (the plant integrated up to now, the
reply built) and queues their replies; `recv` hands them back, and when nothing is queued runs
the drives' timers (an ODrive's heartbeat, a drive's watchdog, an injected fault), letting time
pass while it waits. The side's driver, its codecs and its bus calls are exactly those of a real
bus; what is gone is the drive's own thread, and with it two thread hand-offs under the GIL a
frame (about 170-310 µs a tick of a 1 kHz side, docs/results.md). A drive answers at once here,
as `can.sim.reply_latency_s = 0` says. `python -m sim.drives.side` registers a side's drives and
then runs the side in the same process; python-can finds the interface through this package's
`can.interface` entry point.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any, Protocol

import can

INTERFACE = "teleop_sim"
IDLE_S = 0.0002           # a recv with nothing queued lets this much time pass, then looks again
TIMERS_S = 0.002          # the drives' timers (heartbeats 100 ms, watchdogs 50 ms and up) at most
                          # this often, or at their cyclic frames' period if shorter: at 1 kHz not
                          # on every tick's empty drain


class Answers(Protocol):
    def answer(self, msg: can.Message | None, now: float) -> list[can.Message]: ...

    def cyclic_period_s(self) -> float: ...


_DRIVES: dict[str, Answers] = {}
_LOCK = threading.Lock()


def register(channel: str, drives: Answers) -> None:
    """`drives` (a `SimCanMotor` or a `SimBus`) answer on `channel` from now on."""
    with _LOCK:
        if channel in _DRIVES:
            raise ValueError(f"{INTERFACE} channel {channel!r} is served already")
        _DRIVES[channel] = drives


def unregister(channel: str) -> None:
    with _LOCK:
        _DRIVES.pop(channel, None)


class Unwired:
    """The bus a registered drive is built with: it answers through `SimDriveBus`, never sends."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError(f"a {INTERFACE} drive answers through its bus, not by sending")

    def shutdown(self) -> None:
        pass


class SimDriveBus(can.BusABC):
    """The python-can bus of a `teleop_sim` channel (see the module doc)."""

    def __init__(self, channel: Any = None, **kwargs: Any) -> None:
        with _LOCK:
            drives = _DRIVES.get(str(channel))
        if drives is None:
            raise can.CanInitializationError(
                f"no simulated drive serves {INTERFACE} channel {channel!r}: "
                f"`python -m sim.drives.side` registers a side's drives before the side runs")
        self.drives = drives
        self._queue: deque[can.Message] = deque()
        self._timers_at = 0.0
        self._timers_s = min(TIMERS_S, drives.cyclic_period_s())
        self.channel_info = f"{INTERFACE}:{channel}"
        super().__init__(channel=channel, **{k: v for k, v in kwargs.items()
                                             if k in ("can_filters", "state")})

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._queue.extend(self._stamped(self.drives.answer(msg, time.perf_counter())))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._queue:
            self._timers()
        if not self._queue and timeout:
            time.sleep(min(timeout, IDLE_S))
            self._timers()
        return (self._queue.popleft() if self._queue else None), False

    def _timers(self) -> None:
        now = time.perf_counter()
        if now - self._timers_at >= self._timers_s:     # not on every empty drain of every tick
            self._timers_at = now
            self._queue.extend(self._stamped(self.drives.answer(None, now)))

    @staticmethod
    def _stamped(msgs: list[can.Message]) -> list[can.Message]:
        t = time.time()
        for m in msgs:
            m.timestamp = t
        return msgs
