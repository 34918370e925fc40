"""The playout (de-jitter) buffer: steady lag under jitter, loss and skipped ticks."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from common.packet import Packet
from common.config import load_config
from transport.link import Received
from transport.playout import (TICK_MASK, LagWindow, Playout, PlayoutParams, playout_params,
                               tick_flags, unwrap_tick)
import pytest

pytestmark = pytest.mark.pure

P_NS = 1_000_000


def rx(tick, send_ns, seq, flags=None):
    return Received(Packet(float(tick), 0.0, 0.0, 0.0, 0.0, 0.0), seq, send_ns, 0.0,
                    tick_flags(tick) if flags is None else flags, send_ns, 0)


def run(params, sender_ticks, delays, lost=(), phase_ns=300_000, own_ticks=None):
    """Feed a receiver ticking at own_ticks (default 0..) the messages of a sender whose n-th
    message leaves at its tick `sender_ticks[n]` (+ phase) and is delivered `delays[n]` ns
    later; returns per receiver tick (own tick, tick of the sample used or None)."""
    buf = Playout(params)
    sends = [(int(t) * P_NS + phase_ns, int(t), i + 1) for i, t in enumerate(sender_ticks)]
    due = sorted((s + int(d), t, s, q) for (s, t, q), d, in zip(sends, delays) if q - 1 not in lost)
    last = sender_ticks[-1] + 1 + int(max(delays)) // P_NS + 2
    own_ticks = range(last) if own_ticks is None else own_ticks
    out, j, newest = [], 0, 0
    buf.behind_log = []
    for k in own_ticks:
        now = k * P_NS
        arrivals = []
        while j < len(due) and due[j][0] <= now:
            _, t, s, q = due[j]
            j += 1
            if q > newest:                       # the link rejects stale messages
                newest = q
                arrivals.append(rx(t, s, q))
        got = buf.step(k, now, arrivals)
        out.append((k, None if got is None else int(got.packet.x1)))
        buf.behind_log.append(buf.behind)
    return out, buf


def lags(out, start=0, stop=None):
    return [k - t for k, t in out[start:stop] if t is not None]


STEADY = PlayoutParams(True, 0.99, 20, P_NS)
NEWEST = PlayoutParams(False, 0.99, 20, P_NS)


@given(st.lists(st.integers(1, 700), min_size=1, max_size=60), st.integers(0, 10_000),
       st.integers(0, 400_000))
def test_unwrap_recovers_ticks_across_any_gap(steps, start, jitter):
    ticks = np.cumsum([start, *steps])
    t_prev = int(ticks[0])
    for a, b in zip(ticks[:-1], ticks[1:]):
        got = unwrap_tick(int(a), int(a) * P_NS, int(b) & TICK_MASK, int(b) * P_NS + jitter, P_NS)
        assert got == b
        t_prev = got
    assert t_prev == ticks[-1]


@settings(max_examples=60)
@given(st.lists(st.integers(-3, 12), min_size=1, max_size=400), st.sampled_from([0.5, 0.9, 0.99]),
       st.integers(5, 100))
def test_lag_window_is_the_quantile_of_the_recent_offsets(offsets, q, window):
    w = LagWindow(q, window)
    for i, o in enumerate(offsets):
        got = w.add(o)
        recent = offsets[max(0, i + 1 - window):i + 1]
        assert got == int(np.quantile(recent, q, method="inverted_cdf"))


def test_a_two_valued_delay_becomes_a_constant_one():
    rng = np.random.default_rng(3)
    n = 3000
    # a packet lands just before or just after the receiver's tick: 0.6 or 1.1 periods
    delays = np.where(rng.random(n) < 0.3, 1.1e6, 0.6e6)
    steady, buf = run(STEADY, range(n), delays)
    newest, _ = run(NEWEST, range(n), delays)
    assert set(lags(newest, 1000, n)) == {1, 2}
    assert set(lags(steady, 1000, n)) == {2}        # the 99 % quantile, every tick
    assert buf.late <= 0.01 * n


def test_rare_late_packets_neither_move_the_lag_nor_are_waited_for():
    n = 4000
    delays = np.full(n, 0.6e6)
    delays[2000:2008] = 9.6e6                       # one 8-packet burst delayed by 9 ms
    out, buf = run(STEADY, range(n), delays, own_ticks=range(n + 1))
    assert set(lags(out, 500)) - {1} <= set(range(2, 12))
    held = [k for k, lag in zip(range(500, len(out)), lags(out, 500)) if lag != 1]
    assert 0 < len(held) <= 20                      # only the burst itself is held over
    assert buf.late == len(held)


def test_a_lost_sample_holds_the_previous_one_and_counts():
    n = 1500
    lost = {700, 900, 901}
    out, buf = run(STEADY, range(n), np.full(n, 0.5e6), lost=lost, own_ticks=range(n + 1))
    used = dict(out)
    # own tick k uses sample k - 1; a lost one is replaced by the newest older sample
    assert (used[700], used[701], used[702]) == (699, 699, 701)
    assert (used[901], used[902], used[903]) == (899, 899, 902)
    assert buf.late == 3


def test_a_sender_that_skips_deadlines_does_not_shift_the_lag():
    n = 3000
    ticks = [t for t in range(n) if not (1000 <= t < 1040 or 2000 <= t < 2003)]  # two overruns
    out, _ = run(STEADY, ticks, np.full(len(ticks), 0.5e6))
    got = dict(out)
    # after each gap the buffer uses the sender's sample of one tick ago, as before it
    assert got[999] == 998 and got[1041] == 1040 and got[2004] == 2003 and got[2900] == 2899


def test_never_more_than_max_extra_behind_the_newest():
    n = 3000
    delays = np.where(np.arange(n) < 1500, 12.5e6, 0.5e6)   # the path gets 12 ms faster
    p = PlayoutParams(True, 0.99, 5, P_NS)
    out, buf = run(p, range(n), delays, own_ticks=range(n))
    # the lag (13 ticks) would hold the fast samples back 12 ticks; the buffer stops at 5
    assert max(buf.behind_log) == 5
    assert all(k - t <= 6 for k, t in out[1600:])


def test_an_old_peer_without_tick_numbers_gets_the_newest():
    buf = Playout(STEADY)
    for k in range(50):
        got = buf.step(k + 1, (k + 1) * P_NS, [rx(k, k * P_NS, k + 1, flags=0)])
        assert int(got.packet.x1) == k
    assert buf.invalid == 49


def test_ages_of_a_held_sample_grow_with_the_clock():
    buf = Playout(STEADY)
    first = buf.step(1, 10 * P_NS, [rx(0, 0, 1)._replace(age_s=0.0005)])
    again = buf.step(2, 12 * P_NS, [])
    assert first.age_s == 0.0005 and math.isclose(again.age_s, 0.0005 + 0.002)


def test_config_selects_the_mode():
    p = playout_params(load_config(None, ["link.playout=steady", "link.playout_max_ms=7.5"]))
    assert p.steady and p.max_extra == 8 and p.period_ns == P_NS
    assert not playout_params(load_config(None, [])).steady
