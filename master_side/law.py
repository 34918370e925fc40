"""The master's half of the four-channel law (16) and its safe behaviour."""

from __future__ import annotations

from typing import Any

from common.control.law import LawParams


def master_command(p: LawParams, x1: Any, x2: Any, x1_remote: Any, x2_remote: Any,
                   uf_remote: Any, gain: Any = 1.0) -> Any:
    """Master half of (16): the slave's force fed back, minus PD on the error (unsaturated)."""
    e = x1 - x1_remote
    ed = x2 - x2_remote
    return gain * (uf_remote - p.kp * e - p.kd * ed) / p.force_coeff


def master_safe(p: Any, x1: Any, x2: Any, hold_x: Any) -> Any:
    """Safe mode: no force channel, local damping only; the operator's hand stays free."""
    return -p.safe_damping * x2
