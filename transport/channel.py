"""Channel models shared by the simulator's exchange and the live link emulation.

One direction of the link injects, per packet: a fixed delay plus a jitter drawn uniformly in
[0, jitter_ms], and a loss drawn from a Bernoulli or a Gilbert–Elliott (two-state, bursty) model.
The receiver then keeps the newest packet it has (highest sequence number received so far); a lost
packet leaves the previous one in force. These functions draw the per-packet delays and losses,
seeded, as numpy arrays, so the simulator and the live emulation use the same draws.

Gilbert–Elliott here is the two-state chain with every packet lost in the bad state and none in
the good one: with mean loss π and mean burst length L, the bad→good probability is r = 1/L and
good→bad is p = π r / (1 − π).
"""

from __future__ import annotations

import math

import numpy as np

from common.config import ChannelConfig
from common.errors import ConfigError


def sample_delays_s(rng: np.random.Generator, n: int, ch: ChannelConfig) -> np.ndarray:
    """One-way delay of each of `n` packets, in seconds."""
    d = np.full(n, ch.delay_ms * 1e-3)
    if ch.jitter_ms > 0.0:
        d += rng.uniform(0.0, ch.jitter_ms * 1e-3, n)
    return d


def gilbert_elliott_probs(loss: float, burst_length: float) -> tuple[float, float]:
    """(p good→bad, r bad→good) of the Gilbert–Elliott chain with this mean loss and burst."""
    r = 1.0 / burst_length
    if loss >= 1.0:
        return 1.0, 0.0
    p = loss * r / (1.0 - loss)
    if p > 1.0:
        raise ConfigError(
            f"link loss {loss} with burst_length {burst_length} is impossible: a mean loss that "
            f"high needs burst_length ≥ {loss / (1.0 - loss):.3g}")
    return p, r


def sample_losses(rng: np.random.Generator, n: int, ch: ChannelConfig) -> np.ndarray:
    """True where a packet is lost, for `n` packets in order."""
    if ch.loss <= 0.0:
        return np.zeros(n, dtype=bool)
    if ch.loss >= 1.0:
        return np.ones(n, dtype=bool)
    if ch.loss_model == "bernoulli":
        return rng.random(n) < ch.loss
    p, r = gilbert_elliott_probs(ch.loss, ch.burst_length)
    # Alternate good and bad sojourns, each geometric; start from the stationary distribution.
    out = np.zeros(n, dtype=bool)
    bad = bool(rng.random() < ch.loss)
    i = 0
    while i < n:
        length = int(rng.geometric(r if bad else p))
        if bad:
            out[i:i + length] = True
        i += length
        bad = not bad
    return out


def delay_samples(delays_s: np.ndarray, dt: float) -> np.ndarray:
    """Delay in whole control samples: a packet sent at sample k is usable from k + this."""
    return np.ceil(delays_s / dt - 1e-9).astype(np.int64)


def newest_received(arrival: np.ndarray, lost: np.ndarray, n_steps: int) -> np.ndarray:
    """For each sample n, the newest sequence number received by then (−1 before the first).

    `arrival[k]` is the sample from which packet k is usable; `lost[k]` drops it.
    """
    best = np.full(n_steps, -1, dtype=np.int64)
    k = np.arange(len(arrival))
    ok = (~lost) & (arrival < n_steps)
    np.maximum.at(best, arrival[ok], k[ok])
    return np.maximum.accumulate(best)


def max_lag_samples(ch: ChannelConfig, dt: float) -> int:
    """The most samples a packet can take to arrive on this channel."""
    return int(math.ceil((ch.delay_ms + ch.jitter_ms) * 1e-3 / dt - 1e-9))
