"""The four-channel bilateral law (16), one half per side, as pure functions.

    u(m) = ( u_f(s) − k_p e_p − k_d ė_p ) / k(m)        master half
    u(s) = ( u_f(m) + k_p e_p + k_d ė_p ) / k(s)        slave half

with e_p = x1(m) − x1(s) and the sign of the slave line the spec settles (so that subtracting the
two closed loops gives (17)). Each half uses the newest *received* remote values. ``gain`` in
[0, 1] scales everything that depends on the remote side: the runtime ramps it in at start and
after a link loss; 1 is the paper's law.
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


def master_command(p: LawParams, x1: Any, x2: Any, x1_remote: Any, x2_remote: Any,
                   uf_remote: Any, gain: Any = 1.0) -> Any:
    """Master half of (16): the slave's force fed back, minus PD on the error (unsaturated)."""
    e = x1 - x1_remote
    ed = x2 - x2_remote
    return gain * (uf_remote - p.kp * e - p.kd * ed) / p.force_coeff


def slave_command(p: LawParams, x1: Any, x2: Any, x1_remote: Any, x2_remote: Any,
                  uf_remote: Any, gain: Any = 1.0) -> Any:
    """Slave half of (16): the operator's force fed forward, plus PD toward the master."""
    e = x1_remote - x1
    ed = x2_remote - x2
    return gain * (uf_remote + p.kp * e + p.kd * ed) / p.force_coeff


def saturate(u: Any, u_max: Any) -> Any:
    """Clip the command to ±u_max (float or array)."""
    if type(u) is float:
        return -u_max if u < -u_max else (u_max if u > u_max else u)
    return np.minimum(np.maximum(u, -u_max), u_max)


HALVES = {"master": master_command, "slave": slave_command}
