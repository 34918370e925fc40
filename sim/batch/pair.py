"""Both roles as one, over arrays stacked [master | slave]: how the batch simulator runs the
shared side step once per sample for both sides of every run.

`stacked_role(B)` is a `Role` whose every piece splits its arguments into the master's half
(the first B entries of the last axis) and the slave's, calls `MASTER`'s and `SLAVE`'s own
piece on each, and joins the results. Scalars, and arrays that are not of the stacked size, go
to both halves unchanged. Nothing of either role is written again here.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import numpy as np

from common.control.role import Role
from master_side.role import MASTER
from slave_side.role import SLAVE


_SPLIT_PARAMS: dict[tuple[int, int], tuple[Any, tuple[Any, Any]]] = {}


def split(x: Any, B: int) -> tuple[Any, Any]:
    """(master's half, slave's half) of a value stacked over 2B entries."""
    if isinstance(x, np.ndarray):
        if x.ndim and x.shape[-1] == 2 * B:
            return x[..., :B], x[..., B:]
        return x, x
    if isinstance(x, tuple):
        halves = [split(v, B) for v in x]
        make = type(x)._make if hasattr(x, "_fields") else tuple
        return make(h[0] for h in halves), make(h[1] for h in halves)
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        # parameters: frozen, and the same objects every sample, so split once
        hit = _SPLIT_PARAMS.get((id(x), B))
        if hit is not None and hit[0] is x:
            return hit[1]
        kw: list[dict[str, Any]] = [{}, {}]
        for f in dataclasses.fields(x):
            a, b = split(getattr(x, f.name), B)
            kw[0][f.name], kw[1][f.name] = a, b
        halves = type(x)(**kw[0]), type(x)(**kw[1])
        if type(x).__dataclass_params__.frozen:       # type: ignore[attr-defined]
            if len(_SPLIT_PARAMS) > 64:
                _SPLIT_PARAMS.clear()
            _SPLIT_PARAMS[(id(x), B)] = (x, halves)
        return halves
    return x, x


def join(a: Any, b: Any, B: int) -> Any:
    """The stacked value of two halves (`split`'s inverse); equal scalars stay scalars."""
    if isinstance(a, tuple):
        parts = [join(u, v, B) for u, v in zip(a, b)]
        return type(a)._make(parts) if hasattr(a, "_fields") else tuple(parts)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a = np.broadcast_to(a, np.shape(b)[:-1] + (B,)) if np.ndim(a) == 0 else a
        b = np.broadcast_to(b, np.shape(a)[:-1] + (B,)) if np.ndim(b) == 0 else b
        return np.concatenate([a, b], axis=-1)
    if a == b:
        return a
    return np.concatenate([np.full(B, a, dtype=float), np.full(B, b, dtype=float)])


def _both(master: Callable[..., Any], slave: Callable[..., Any], B: int) -> Callable[..., Any]:
    def piece(*args: Any) -> Any:
        halves = [split(a, B) for a in args]
        return join(master(*(h[0] for h in halves)), slave(*(h[1] for h in halves)), B)
    return piece


def stacked_role(B: int) -> Role:
    """`MASTER` on entries [0, B) and `SLAVE` on [B, 2B) of every stacked array."""
    pieces = {f.name: _both(getattr(MASTER, f.name), getattr(SLAVE, f.name), B)
              for f in dataclasses.fields(Role) if callable(getattr(MASTER, f.name))}
    return Role(name="pair", peer="pair", receives="", **pieces)


ROLES: dict[str, Role] = {MASTER.name: MASTER, SLAVE.name: SLAVE}
