"""The loop pacer's deadline arithmetic (no assertion on wall-clock timing)."""

import time

from common.runtime.pacer import Pacer
import pytest

pytestmark = pytest.mark.system


def test_aligned_deadlines_sit_on_multiples_of_the_period_and_count_missed_ones():
    p = Pacer(0.001, spin_us=0.0, align=True)
    p.start()
    assert p.start_ns % p.period_ns == 0
    for _ in range(5):
        t = p.wait()
        assert p.next_ns % p.period_ns == 0 and t >= p.next_ns
    before = p.index
    time.sleep(0.0105)                      # miss about ten deadlines
    p.wait()
    assert p.index - before >= 10           # the index counts deadlines, missed ones included
    assert p.ticks == 6 and p.overruns >= 9
    assert p.next_ns % p.period_ns == 0     # re-anchored on the same grid


def test_two_pacers_started_apart_share_one_grid():
    a, b = Pacer(0.001, 0.0, align=True), Pacer(0.001, 0.0, align=True)
    a.start()
    time.sleep(0.00037)
    b.start()
    a.wait()
    b.wait()
    assert (a.next_ns - b.next_ns) % a.period_ns == 0


def test_unaligned_deadlines_follow_the_start():
    p = Pacer(0.001, spin_us=0.0, align=False)
    t0 = p.start()
    p.wait()
    assert p.next_ns == t0 + p.period_ns


def test_histogram_percentiles_are_those_of_the_samples_to_the_microsecond():
    import numpy as np

    from common.runtime.pacer import HIST_US, Histogram
    rng = np.random.default_rng(7)
    samples = np.concatenate([rng.integers(0, 80, 5000), rng.integers(300, 20000, 60),
                              [HIST_US + 5]])         # one beyond the range: the overflow bin
    h = Histogram()
    for us in samples.tolist():
        h.add(us)
    clipped = np.minimum(samples, HIST_US - 1)
    for q in (50, 90, 99, 99.9):
        # the smallest value with at least q % of the samples at or below it
        want = np.sort(clipped)[int(np.ceil(q / 100 * len(samples))) - 1]
        assert h.percentile(q) == want
    assert h.summary()["max"] == HIST_US + 5 and h.summary()["n"] == len(samples)
    assert np.isnan(Histogram().summary()["p50"])
