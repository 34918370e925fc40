"""The oracle of the instability guard's trip (the crate's `guard::trips`,
common/core/src/guard.rs): whether the measures are past their thresholds, or not a number."""

from __future__ import annotations

from typing import Any

# sign changes per window below which the high-passed command is not an oscillation
MIN_CROSSINGS = 4


def oscillation(p: Any, s: Any) -> Any:
    """RMS of the high-passed command as a fraction of u_max while it alternates (else 0)."""
    return (s.hp2 ** 0.5) / p.u_max * (s.zc / p.a >= MIN_CROSSINGS)


def guard_trips(p: Any, s: Any) -> Any:
    """Whether the measures are past their thresholds, or not a number (armed or not, as in
    `guard_step`): a bool, or a mask on arrays."""
    armed = s.n >= p.arm_ticks
    osc = oscillation(p, s)
    return (armed & ((s.sat > p.saturation_fraction) | (osc > p.oscillation_fraction))) | (osc != osc)
