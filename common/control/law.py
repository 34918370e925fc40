"""The four-channel bilateral law (16): its parameters and the saturation both halves share.

    u(m) = ( u_f(s) − k_p e_p − k_d ė_p ) / k(m)        master half
    u(s) = ( u_f(m) + k_p e_p + k_d ė_p ) / k(s)        slave half

with e_p = x1(m) − x1(s) and the sign of the slave line the spec settles (so that subtracting the
two closed loops gives (17)). Each half uses the newest *received* remote values. ``gain`` in
[0, 1] scales everything that depends on the remote side: the runtime ramps it in at start and
after a link loss; 1 is the paper's law. Each half is its role's own
(`master_side.law`, `slave_side.law`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from common.config import Config


@dataclass(frozen=True, slots=True)
class LawParams:
    kp: Any = 2.0
    kd: Any = 0.05
    force_coeff: Any = 1.0   # k(m) = k(s), the nominal one
    u_max: Any = 20.0


def law_params(cfg: Config) -> LawParams:
    b = cfg.bilateral
    return LawParams(kp=b.kp, kd=b.kd, force_coeff=cfg.nominal.force_coeff, u_max=b.u_max)


def saturate(u: Any, u_max: Any) -> Any:
    """Clip the command to ±u_max (float or array)."""
    if type(u) is float:
        return -u_max if u < -u_max else (u_max if u > u_max else u)
    return np.minimum(np.maximum(u, -u_max), u_max)

