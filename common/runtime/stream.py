"""The live streams of a side (the Foxglove view, the ROS 2 topic), fed off the loop's thread.

The loop hands what it logs to a `StreamTap`: every `every`-th tick record, each event, and the
statistics of each second. The tap only appends to a bounded deque that drops its oldest entry
when full (counted); one thread of its own empties it and calls the streams. A stream that is
slow, a client that stalls or a socket that is gone therefore costs the loop one append, never a
wait. Like the MCAP writer (`McapSink.gate`), the thread keeps off the GIL near the loop's
deadlines.

A stream is any object with `every` (it takes the ticks whose index is a multiple of it) and
`tick(t_ns, rec)`, `event(t_ns, kind, detail, t_s)`, `stats(topic, schema, t_ns, rec)`,
`close()`; the streams themselves live above `common` (`transport.live`, `transport.ros2`).
The loop stamps what it hands over on CLOCK_MONOTONIC, as it does for the log; the streams get
each stamp as the log's time, wall clock, `wall_offset_ns` added (`common.log.mcaplog`).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import Any, Sequence

from common.runtime.cpu import name_this_thread

THREAD_NAME = "teleop-stream"
GATE_GUARD = 0.3          # of a period: the thread does not start an item closer to a deadline
IDLE_WAKE_S = 0.05        # the thread's wake-up while nothing is queued (bounds its own latency)

TICK, EVENT, STATS = 0, 1, 2


class StreamTap:
    """The loop's end of the streams: `tick`, `event` and `stats` only append to the queue."""

    def __init__(self, streams: Sequence[Any], size: int, period_s: float,
                 wall_offset_ns: int = 0):
        self.streams = list(streams)
        self.wall_offset_ns = wall_offset_ns
        self.every = math.gcd(*[max(1, int(s.every)) for s in self.streams]) or 1
        self.size = size
        self._q: deque = deque(maxlen=size)
        self._n = 0
        self.dropped = 0          # oldest entries pushed out of a full queue
        self.queued_max = 0       # the most entries the queue held at once
        self.errors: dict[str, int] = {}
        self.first_error: dict[str, str] = {}
        self._clock: Any = None
        self._wake_s = min(IDLE_WAKE_S, max(1e-3, self.every * period_s))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=THREAD_NAME, daemon=True)
        self._thread.start()

    # -- the loop's side: appends only ------------------------------------------------------

    def _put(self, item: tuple) -> None:
        q = self._q
        n = len(q)
        if n >= self.size:
            self.dropped += 1     # the append below pushes the oldest out
        elif n >= self.queued_max:
            self.queued_max = n + 1
        q.append(item)

    def tick(self, t_ns: int, rec: Any) -> None:
        n = self._n
        self._n = n + 1
        if n % self.every == 0:
            self._put((TICK, n, t_ns, rec))

    def event(self, t_ns: int, kind: str, detail: str, t_s: float) -> None:
        self._put((EVENT, t_ns, kind, detail, t_s))

    def stats(self, topic: str, schema: str, t_ns: int, rec: dict) -> None:
        self._put((STATS, topic, schema, t_ns, rec))

    def gate(self, clock: Any) -> None:
        """Keep the thread off the GIL within GATE_GUARD of `clock`'s next deadline (a `Pacer`:
        `next_ns`, `period_ns`, on perf_counter_ns)."""
        self._clock = clock

    # -- the thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        name_this_thread(THREAD_NAME)
        q = self._q
        while True:
            stopping = self._stop.wait(self._wake_s)
            while q:
                self._hold_off()
                try:
                    item = q.popleft()
                except IndexError:
                    break
                self._dispatch(item)
            if stopping:
                return

    def _hold_off(self) -> None:
        c = self._clock
        if c is None:
            return
        left = c.next_ns - time.perf_counter_ns()
        if 0 <= left < GATE_GUARD * c.period_ns:
            time.sleep((left + 50_000) * 1e-9)     # just past the deadline: the tick has the GIL

    def _dispatch(self, item: tuple) -> None:
        kind, wall = item[0], self.wall_offset_ns
        for s in self.streams:
            try:
                if kind == TICK:
                    if item[1] % s.every == 0:
                        s.tick(item[2] + wall, item[3])
                elif kind == EVENT:
                    s.event(item[1] + wall, *item[2:])
                else:
                    s.stats(item[1], item[2], item[3] + wall, item[4])
            except Exception as err:  # noqa: BLE001 - a stream's failure must not end the others
                name = type(s).__name__
                self.errors[name] = self.errors.get(name, 0) + 1
                self.first_error.setdefault(name, f"{type(err).__name__}: {err}")

    def close(self, timeout_s: float = 2.0) -> dict[str, Any]:
        """Empty the queue, stop the thread, close the streams; returns `summary()`."""
        self._stop.set()
        self._thread.join(timeout_s)
        for s in self.streams:
            try:
                s.close()
            except Exception as err:  # noqa: BLE001 - the exit path goes on
                self.first_error.setdefault(type(s).__name__, f"close: {err}")
        return self.summary()

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"every": self.every, "queue": self.size,
                               "queued_max": self.queued_max, "dropped": self.dropped}
        for s in self.streams:
            info = getattr(s, "summary", None)
            if info is not None:
                out[s.name] = info()
        if self.errors:
            out["errors"] = {k: {"count": v, "first": self.first_error.get(k, "")}
                             for k, v in self.errors.items()}
        return out


def decimation(rate_hz: float, period_s: float) -> int:
    """Every how many ticks a stream of `rate_hz` takes one (at least 1)."""
    return max(1, int(round(1.0 / (rate_hz * period_s))))
