"""Comparing two implementations of one equation: within a few units in the last place.

numpy picks its kernels by CPU (AVX2, AVX-512), and a vectorised `sin`, `exp` or `tanh` there
may round differently from `math`'s in the last bit; the same equation written over floats and
over arrays, or for one joint and for an arm, may then differ by an ulp or two on one machine
and not on another. A test of two implementations compares them within `ulps` units in the last
place of the values' scale; bit equality is kept for the same code run twice on the same inputs.
"""

from __future__ import annotations

import numpy as np

ULPS = 8        # a few roundings of one step's arithmetic; a wrong equation is off by far more


def assert_ulps_close(a, b, ulps: int = ULPS, what: str = "") -> None:
    """|a - b| within `ulps` spacings of the larger magnitude, elementwise, with the scale of
    the whole array as the floor (an element near zero after a cancellation is judged at the
    scale of the quantity, not at its own)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    if same.all():
        return
    mag = np.maximum(np.abs(a), np.abs(b))
    scale = float(np.max(mag[np.isfinite(mag)], initial=0.0))
    tol = ulps * np.spacing(np.maximum(mag, scale))
    bad = ~same & ~(np.abs(a - b) <= tol)
    assert not bad.any(), (f"{what}: {int(bad.sum())} of {a.size} values differ by more than "
                           f"{ulps} ulps, first {a[bad].ravel()[0]!r} against {b[bad].ravel()[0]!r}")
