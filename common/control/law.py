"""The four-channel bilateral law (16): its parameters, and the crate's halves and saturation for
the code outside a side's step that applies them (the 7-DOF arm's study loop).

    u(m) = ( u_f(s) − k_p e_p − k_d ė_p ) / k(m)        master half
    u(s) = ( u_f(m) + k_p e_p + k_d ė_p ) / k(s)        slave half

with e_p = x1(m) − x1(s) and the sign of the slave line the spec settles (so that subtracting the
two closed loops gives (17)). Each half uses the newest *received* remote values. ``gain`` in
[0, 1] scales everything that depends on the remote side: the runtime ramps it in at start and
after a link loss; 1 is the paper's law. Each half is its role's own module of the crate
(`common/core/src/master.rs`, `slave.rs`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from common import _core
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


def half(role: str, p: LawParams, x1: Any, x2: Any, x1_remote: Any, x2_remote: Any,
         uf_remote: Any, gain: float = 1.0) -> Any:
    """The half of (16) of `role` ("master" or "slave"), unsaturated; floats or arrays."""
    return _core.law_half(role, p.kp, p.kd, p.force_coeff, x1, x2, x1_remote, x2_remote,
                          uf_remote, gain)


def saturate(u: Any, u_max: Any) -> Any:
    """The command clipped to ±u_max (float or array)."""
    return _core.saturate(u, u_max)
