"""Playout (de-jitter) buffer: each side uses the remote samples at a steady lag.

Two unsynchronised 1 kHz loops over a real link see the newest remote sample's age jump between
two whole samples from tick to tick (on loopback: 0.3 ms, 1.3 ms, 0.3 ms, ... as a packet lands
just before or just after the receiver's tick). The controller then runs on a delay that
switches between k and k+1 samples, and the sliding terms of SMADO/ASMADO turn that switching
into error: in the simulator, ASMADO's maximum synchronisation error is 0.0103° at one sample
each way and 0.0123-0.0139° with the same mean delay drawn as 0 or 1 sample
(`teleop sim --set link.delay_ms=0.5 --set link.jitter_ms=1`).

The buffer (``link.playout = "steady"``) trades a fraction of a sample of delay for a constant
one: every tick it uses the remote sample sent `lag` loop ticks ago, where `lag` is the
`link.playout_quantile` quantile of the delays (own tick at arrival − the message's tick) of the
last `WINDOW` messages, so a rare late packet neither moves it nor is waited for. Ticks count
loop deadlines (overruns included), not messages, so a side that skips ticks does not shift the other's lag: each message
carries its sender's deadline number mod 256 in bits 24-31 of `flags` (`docs/wire.md`). The
target sample missing (lost, or later than usual) holds the newest older one and counts as
late; the buffer never adds more than `link.playout_max_ms` beyond the newest sample.

`Playout.step(own_tick, now_ns, arrivals) → chosen` reads no clock and does no I/O: the runtime
feeds it what the link delivered since the last tick, the simulator (`playout_newest`) the
arrivals its drawn delays give.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, NamedTuple, Sequence

import numpy as np

from common.config import Config
from common.packet import TICK_MASK, TICK_SHIFT, Received, tick_flags


WINDOW = 1000         # arrivals whose delays (in ticks) the lag is the quantile of
TICK_SLACK = 32       # most ticks a message's number may differ from its send time's (jitter)


class PlayoutParams(NamedTuple):
    steady: bool          # False: always the newest sample
    quantile: float       # of the lag distribution that the lag follows
    max_extra: int        # most ticks used behind the newest sample
    period_ns: int        # loop period, to unwrap tick numbers across long gaps


def playout_params(cfg: Config) -> PlayoutParams:
    lk, dt = cfg.link, cfg.runtime.period_s
    return PlayoutParams(lk.playout == "steady", lk.playout_quantile,
                         int(math.ceil(lk.playout_max_ms * 1e-3 / dt - 1e-9)),
                         int(round(dt * 1e9)))


def unwrap_tick(prev_tick: int, prev_send_ns: int, byte: int, send_ns: int, period_ns: int) -> int:
    """The full tick number of a message from its low byte, given the previous message's: the
    candidate nearest the elapsed send time."""
    elapsed = (send_ns - prev_send_ns) / period_ns
    step = (byte - prev_tick) & TICK_MASK
    cycles = round((elapsed - step) / (TICK_MASK + 1))
    return prev_tick + step + (TICK_MASK + 1) * max(0, cycles)


def plausible(step: int, prev_send_ns: int, send_ns: int, period_ns: int) -> bool:
    """A tick step that agrees with the elapsed send time (a sender that does not number its
    ticks, or numbers something else, does not)."""
    return step > 0 and abs(step - (send_ns - prev_send_ns) / period_ns) <= TICK_SLACK


class LagWindow:
    """The `quantile` of the last `window` integer offsets, kept as counts (few distinct values)."""

    def __init__(self, quantile: float, window: int = WINDOW):
        self.quantile, self.window = quantile, window
        self._ring: deque[int] = deque()
        self._counts: dict[int, int] = {}

    def add(self, offset: int) -> int:
        """Count `offset` and return the quantile of the window."""
        self._ring.append(offset)
        self._counts[offset] = self._counts.get(offset, 0) + 1
        if len(self._ring) > self.window:
            old = self._ring.popleft()
            c = self._counts[old] - 1
            if c:
                self._counts[old] = c
            else:
                del self._counts[old]
        need = self.quantile * len(self._ring)
        acc = 0
        for k in sorted(self._counts):
            acc += self._counts[k]
            if acc >= need:
                return k
        return k


def target_tick(lag: int, own_tick: int, newest_tick: int, max_extra: int) -> int:
    """The remote tick to use now: `lag` behind own, never ahead of the newest nor more than
    `max_extra` behind it."""
    return max(min(own_tick - lag, newest_tick), newest_tick - max_extra)


class Playout:
    """The buffer of one receiving side. `step` once per tick."""

    def __init__(self, p: PlayoutParams):
        self.p = p
        self._buf: deque[tuple[int, Any, int]] = deque()   # (tick, Received, at_ns), oldest first
        self._lags = LagWindow(p.quantile)
        self.lag: int | None = None   # own tick − remote tick: the quantile of recent delays
        self.late = 0            # ticks that held an older sample than the target
        self.behind = 0          # ticks the last choice was behind the newest sample
        self._last = -(1 << 62)  # tick of the last choice
        self.invalid = 0         # messages whose tick number did not advance (old peers)
        self._held: tuple | None = None   # newest mode: (Received, at_ns) of the newest

    def step(self, own_tick: int, now_ns: int, arrivals: Sequence) -> Any:
        """Take this tick's arrivals (delivery order, each newer than the last) and return the
        remote sample to use, its `age_s` brought to `now_ns`; None before the first."""
        p, buf = self.p, self._buf
        if not p.steady:
            # the newest sample: no tick numbers, no window (this runs every tick)
            if arrivals:
                rx = arrivals[-1]
                self._held = (rx, now_ns)
                return rx           # taken now: its age is at now already
            return None if self._held is None else _aged(*self._held, now_ns)
        fallback = False
        for rx in arrivals:
            byte = (rx.flags >> TICK_SHIFT) & TICK_MASK
            if buf:
                last_tick, last_rx, _ = buf[-1]
                tick = unwrap_tick(last_tick, last_rx.send_ns, byte, rx.send_ns, p.period_ns)
                if not plausible(tick - last_tick, last_rx.send_ns, rx.send_ns, p.period_ns):
                    self.invalid += 1
                    fallback = True
                    tick = last_tick + max(1, round((rx.send_ns - last_rx.send_ns) / p.period_ns))
            else:
                tick = byte
            buf.append((tick, rx, now_ns))
            # the delay of this message, in ticks: a silent stretch adds nothing
            self.lag = self._lags.add(own_tick - tick)
        if not buf:
            return None
        newest = buf[-1]
        while buf[0][0] < newest[0] - p.max_extra:
            buf.popleft()
        chosen = newest
        if not fallback and self.lag is not None:
            # never back in the remote's time: a lag that grows holds the last sample instead
            target = max(target_tick(self.lag, own_tick, newest[0], p.max_extra), self._last)
            for e in buf:
                if e[0] > target:
                    break
                chosen = e
            self.late += chosen[0] < own_tick - self.lag     # the sample aimed at is not here
        self.behind = newest[0] - chosen[0]
        self._last = chosen[0]
        return _aged(chosen[1], chosen[2], now_ns)


assert Received._fields[3] == "age_s"        # `_aged` makes a Received with a new fourth field


def _aged(rx: Any, at_ns: int, now_ns: int) -> Any:
    """`rx` with its age (true at `at_ns`) brought to `now_ns`."""
    if at_ns == now_ns:     # taken this tick: its age is already at now (no copy a tick)
        return rx
    # a Received (age_s its fourth field) made as the tuple it is: _replace is a Python call
    # of a few µs, on every tick without a new sample
    return tuple.__new__(type(rx), (*rx[:3], rx.age_s + (now_ns - at_ns) * 1e-9, *rx[4:]))


def playout_newest(arrival: np.ndarray, lost: np.ndarray, n_steps: int, p: PlayoutParams
                   ) -> np.ndarray:
    """`transport.channel.newest_received` through the buffer: for each sample n, the packet a
    side with this buffer uses (−1 before the first). Packet k leaves at sample k and is
    usable from sample `arrival[k]`; the same `Playout` as the processes' chooses."""
    buf = Playout(p)
    out = np.full(n_steps, -1, dtype=np.int64)
    order = np.argsort(arrival, kind="stable")
    ok = ~lost[order] & (arrival[order] < n_steps)
    order, at = order[ok], arrival[order][ok]
    j, newest = 0, -1
    for n in range(n_steps):
        arrivals = []
        while j < len(order) and at[j] <= n:
            k = int(order[j])
            j += 1
            if k > newest:                       # as the link: a stale packet is rejected
                newest = k
                arrivals.append(Received(None, k, k * p.period_ns, 0.0, tick_flags(k),
                                         n * p.period_ns, 0))
        got = buf.step(n, n * p.period_ns, arrivals)
        if got is not None:
            out[n] = got.seq
    return out
