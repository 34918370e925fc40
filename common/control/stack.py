"""Per-joint (or per-run) parameters as one parameter set over arrays.

`stack(objs)`: the dataclass whose every field is the objects' common value where they agree
(kept a scalar, so a uniform arm costs what one joint does) and an array over the objects where
they differ. The processes stack the joints of an arm with it, the batch simulator its runs.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import numpy as np


def stack(objs: list[Any], double: bool = False) -> Any:
    """One dataclass of `objs`' fields; `double`: arrays repeated twice ([master | slave])."""
    kw = {}
    for f in fields(objs[0]):
        vals = [getattr(o, f.name) for o in objs]
        if all(v == vals[0] for v in vals) or isinstance(vals[0], (str, bool)):
            kw[f.name] = vals[0]
        else:
            a = np.asarray(vals, dtype=float)
            kw[f.name] = np.concatenate([a, a]) if double else a
    return type(objs[0])(**kw)
