"""The slave's half of the four-channel law (16) and its safe behaviour."""

from __future__ import annotations

from typing import Any

from common.control.law import LawParams


def slave_command(p: LawParams, x1: Any, x2: Any, x1_remote: Any, x2_remote: Any,
                  uf_remote: Any, gain: Any = 1.0) -> Any:
    """Slave half of (16): the operator's force fed forward, plus PD toward the master."""
    e = x1_remote - x1
    ed = x2_remote - x2
    return gain * (uf_remote + p.kp * e + p.kd * ed) / p.force_coeff


def slave_safe(p: Any, x1: Any, x2: Any, hold_x: Any) -> Any:
    """Safe mode: hold the position it had when the link went, with damping."""
    return p.hold_stiffness * (hold_x - x1) - p.safe_damping * x2
