"""The export's resampling: the causal low-pass (`sim.logs.lerobot.causal_lowpass`) is a 2nd-
order Butterworth that uses no later sample, and a frame takes the newest sample at or before
its time."""

import math

import numpy as np
import pytest

from sim.logs.lerobot import at_frames, causal_lowpass

pytestmark = pytest.mark.pure

DT = 0.001
FC = 20.0


def gain(f_hz: float) -> float:
    """The filter's steady-state amplitude gain at `f_hz`, measured on a long sine."""
    t = np.arange(20000) * DT
    y = causal_lowpass(np.sin(2 * math.pi * f_hz * t)[:, None], FC, DT)[:, 0]
    # its amplitude over the last 10 s (whole periods of every frequency used), past the start
    w = 2 * math.pi * f_hz * t[10000:]
    return float(math.hypot(2 * np.mean(y[10000:] * np.sin(w)), 2 * np.mean(y[10000:] * np.cos(w))))


def test_no_output_before_its_input():
    x = np.zeros((400, 2))
    x[250, 0] = 1.0
    x[300:, 1] = 1.0
    y = causal_lowpass(x, FC, DT)
    assert np.all(y[:250, 0] == 0.0) and np.all(y[:300, 1] == 0.0)
    assert y[250, 0] > 0 and y[300, 1] > 0


def test_a_constant_passes_unchanged_from_the_first_sample():
    y = causal_lowpass(np.full((500, 3), [2.5, -1.0, 0.0]), FC, DT)
    np.testing.assert_allclose(y, np.full((500, 3), [2.5, -1.0, 0.0]), rtol=1e-12, atol=1e-12)


def test_the_gain_is_butterworths():
    # a Butterworth by the bilinear transform, pre-warped at the cut-off: the analog response
    # 1/√(1 + (f/fc)⁴) with f/fc warped to tan(πf·dt)/tan(πfc·dt). Measured after 10 s, when
    # the start's transient has decayed by |pole|^10000 ≈ 1e-386, by a fit over whole periods:
    # it is the formula to rounding, 1e-6 leaves room for the sums' rounding
    def butterworth(f):
        w = math.tan(math.pi * f * DT) / math.tan(math.pi * FC * DT)
        return 1 / math.sqrt(1 + w ** 4)
    assert gain(FC) == pytest.approx(1 / math.sqrt(2), rel=1e-6)
    for f in (2.0, 50.0, 100.0):
        assert gain(f) == pytest.approx(butterworth(f), rel=1e-6), f
    assert gain(100.0) < 0.04            # 5 × the cut-off: −28 dB


def test_a_frame_holds_the_newest_sample_at_or_before_it():
    t = np.array([0, 10, 20, 30], dtype=np.int64)
    y = np.array([[1.0], [2.0], [3.0], [4.0]])
    got = at_frames(t, y, np.array([0, 9, 10, 29, 30], dtype=np.int64))
    assert got[:, 0].tolist() == [1.0, 1.0, 2.0, 3.0, 4.0]
