"""Link emulation on receipt: each accepted message is dropped or held until its due time.

One `ChannelEmulator` per receiving side, for the direction it receives (the master emulates
``link.s2m``, the slave ``link.m2s``). The per-packet draws come from `transport.channel` with
the simulator's seeding (``default_rng([link.seed, 0 for m2s | 1 for s2m])``) and are indexed by
the sender's sequence number, drawn block by block, so with blocks as long as a simulated run a
live link and `sim.batch.experiment` inject the same delays and losses. A message of sequence ``k``
(the k-th packet, index ``k − 1``) that arrives at ``t`` is dropped if ``lost[k−1]``, else it is
delivered at ``t + delay[k−1]``; the reader then takes the newest delivered (highest seq), and
one older than what it already holds is ignored, exactly as ``channel.newest_received`` does.

With nothing configured (no delay, jitter or loss) messages pass through: delivered on arrival.
"""

from __future__ import annotations

import heapq
import itertools
from collections import deque
from typing import Any, Sequence

import numpy as np

from common.config import ChannelConfig

from transport.channel import sample_delays_s, sample_losses

DIRECTIONS = ("m2s", "s2m")
BLOCK = 1 << 16   # packets per block of draws (65 s at 1 kHz); bursts are cut only at block ends


def percentiles(samples: Any, scale: float = 1.0) -> dict[str, float | int | None]:
    """p50/p90/p99/max/mean and count of a sample window, times `scale`."""
    a = np.asarray(samples, dtype=float)
    if a.size == 0:
        return {"n": 0, "p50": None, "p90": None, "p99": None, "max": None, "mean": None}
    p50, p90, p99 = np.percentile(a, [50, 90, 99]) * scale
    return {"n": int(a.size), "p50": float(p50), "p90": float(p90), "p99": float(p99),
            "max": float(a.max() * scale), "mean": float(a.mean() * scale)}


class ChannelEmulator:
    """One direction of the emulated link, applied where messages are received."""

    def __init__(self, ch: ChannelConfig, seed: int, direction: str, window: int = 60000,
                 block: int = BLOCK):
        if direction not in DIRECTIONS:
            raise ValueError(f"direction {direction!r} is not one of {', '.join(DIRECTIONS)}")
        self.ch = ch
        self.direction = direction
        self.active = ch.delay_ms > 0.0 or ch.jitter_ms > 0.0 or ch.loss > 0.0
        self._rng = np.random.default_rng([seed, DIRECTIONS.index(direction)])
        self._block = block
        self._base = 0                                  # index of the first draw held
        self._delay_ns = np.zeros(0, dtype=np.int64)
        self._lost = np.zeros(0, dtype=bool)
        self._heap: list[tuple[int, int, int, Any]] = []
        self._tie = itertools.count()
        self.offered = 0
        self.dropped = 0
        self._drawn_delay_ns: deque[int] = deque(maxlen=window)

    def _draws(self, index: int) -> tuple[int, bool]:
        if index < self._base:          # older than the block held: a fresh draw of the same law
            return self._fresh()
        while index >= self._base + len(self._lost):
            start = self._base + len(self._lost)
            if index >= start + self._block:
                start = index           # far jump: skip ahead rather than draw every block
            d = sample_delays_s(self._rng, self._block, self.ch)
            self._delay_ns = np.round(d * 1e9).astype(np.int64)
            self._lost = sample_losses(self._rng, self._block, self.ch)
            self._base = start
        i = index - self._base
        return int(self._delay_ns[i]), bool(self._lost[i])

    def _fresh(self) -> tuple[int, bool]:
        d = sample_delays_s(self._rng, 1, self.ch)
        return int(round(d[0] * 1e9)), bool(sample_losses(self._rng, 1, self.ch)[0])

    def offer(self, seq: int, arrival_ns: int, item: Any) -> bool:
        """Take a received message; False if the emulation drops it."""
        self.offered += 1
        due = arrival_ns
        if self.active:
            delay_ns, lost = self._draws(seq - 1)
            if lost:
                self.dropped += 1
                return False
            self._drawn_delay_ns.append(delay_ns)
            due += delay_ns
        heapq.heappush(self._heap, (due, next(self._tie), arrival_ns, item))
        return True

    def due(self, now_ns: int) -> Sequence[tuple[int, int, Any]]:
        """(due_ns, arrival_ns, item) of every held message due by `now_ns`, in due order."""
        h = self._heap
        if not h or h[0][0] > now_ns:       # most calls (twice a tick): nothing due
            return ()
        out = []
        while h and h[0][0] <= now_ns:
            due, _, arrival, item = heapq.heappop(h)
            out.append((due, arrival, item))
        return out

    @property
    def held(self) -> int:
        return len(self._heap)

    def injected(self) -> dict[str, Any]:
        """What was injected: the configuration and the draws actually applied."""
        return {
            "direction": self.direction,
            "config": {"delay_ms": self.ch.delay_ms, "jitter_ms": self.ch.jitter_ms,
                       "loss": self.ch.loss, "loss_model": self.ch.loss_model,
                       "burst_length": self.ch.burst_length},
            "active": self.active,
            "offered": self.offered,
            "dropped": self.dropped,
            "loss": self.dropped / self.offered if self.offered else 0.0,
            "delay_ms": percentiles(self._drawn_delay_ns, 1e-6),
        }

    def reset_stats(self) -> None:
        self.offered = 0
        self.dropped = 0
        self._drawn_delay_ns.clear()
