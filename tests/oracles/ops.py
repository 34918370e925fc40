"""The few operations that differ between one joint's Python floats and numpy arrays, for the
oracles (written once for both): `ops(x)` gives (sign, clip, select) for the type of `x`."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np


def sign_f(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def clip_f(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


def select_f(cond: bool, a: float, b: float) -> float:
    return a if cond else b


def clip_a(x: Any, lo: Any, hi: Any) -> Any:
    return np.minimum(np.maximum(x, lo), hi)     # np.clip's wrapper costs more than both


FLOAT_OPS = (sign_f, clip_f, select_f)
ARRAY_OPS = (np.sign, clip_a, np.where)


def ops(x: Any) -> tuple[Callable, Callable, Callable]:
    """(sign, clip, select) for values of the type of `x`."""
    return FLOAT_OPS if type(x) is float else ARRAY_OPS
