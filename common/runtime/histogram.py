"""Bounded-memory histograms of microseconds: the loop's timing and the CAN cycle time."""

from __future__ import annotations

import numpy as np

HIST_US = 100_000           # histogram range: 0 .. 100 ms in 1 µs bins (the last bin is overflow)


class Histogram:
    """Counts of integer microseconds, with exact max; percentiles to 1 µs.

    Also counted per block of `BLOCK_US`, so a percentile is two short cumulative sums (the
    blocks, then one block's bins): tens of µs whatever the max, where a cumulative sum over all
    100,000 bins took milliseconds, too long for the loop's once-a-second statistics."""

    BLOCK_US = 1000

    def __init__(self, size: int = HIST_US):
        self.counts = np.zeros(size, dtype=np.int64)
        self.blocks = np.zeros(-(-size // self.BLOCK_US), dtype=np.int64)
        self.size = size
        self.n = 0
        self.max = 0

    def add(self, us: int) -> None:
        if us < 0:
            us = 0
        if us > self.max:
            self.max = us
        i = us if us < self.size else self.size - 1
        self.counts[i] += 1
        self.blocks[i // self.BLOCK_US] += 1
        self.n += 1

    def percentiles(self, qs: tuple[float, ...]) -> list[float]:
        """The smallest value with at least q % of the samples at or below it, for each q."""
        if self.n == 0:
            return [float("nan")] * len(qs)
        cb = np.cumsum(self.blocks)
        out = []
        for q in qs:
            k = q / 100.0 * self.n
            b = min(int(np.searchsorted(cb, k, side="left")), len(cb) - 1)
            before = int(cb[b - 1]) if b > 0 else 0
            lo = b * self.BLOCK_US
            c = np.cumsum(self.counts[lo:lo + self.BLOCK_US])
            out.append(float(lo + np.searchsorted(c, k - before, side="left")))
        return out

    def percentile(self, q: float) -> float:
        return self.percentiles((q,))[0]

    def summary(self) -> dict[str, float]:
        p50, p99 = self.percentiles((50, 99))
        return {"p50": p50, "p99": p99, "max": float(self.max) if self.n else float("nan"),
                "n": self.n}


class CycleHistogram(Histogram):
    """CAN cycle times (command sent → its reply received), added in nanoseconds, with the
    mean; percentiles exact to 1 µs, the max exact."""

    def __init__(self, max_us: int = 50_000) -> None:
        super().__init__(max_us)
        self.sum_ns = 0
        self.max_ns = 0

    def add_ns(self, dt_ns: int) -> None:
        if dt_ns < 0:
            return
        self.sum_ns += dt_ns
        self.max_ns = max(self.max_ns, dt_ns)
        self.add(dt_ns // 1000)

    def summary(self) -> dict[str, float]:  # type: ignore[override]
        if not self.n:
            return {"n": 0}
        p50, p90, p99 = self.percentiles((50, 90, 99))
        return {"n": self.n, "mean_us": round(self.sum_ns / self.n / 1e3, 1),
                "p50_us": p50, "p90_us": p90, "p99_us": p99,
                "max_us": round(self.max_ns / 1e3, 1),
                "over_max": int(self.counts[-1]), "bin_us": 1}
