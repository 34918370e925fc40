"""The oracle of the state estimates (the crate's `common/core/src/state_estimate.rs`):
``init(p, y1, y2) -> state`` and ``step(p, state, y1, y2, u_prev, dt) -> (state, x1, x2)`` of
each kind, on floats or numpy arrays, by name in `KINDS`; ``p`` is the product's
`StateEstimateParams`."""

from __future__ import annotations

from typing import Any, NamedTuple

from oracles.ops import ops


# -- measured -----------------------------------------------------------------------------------

def measured_init(p: Any, y1: Any, y2: Any) -> tuple:
    return ()


def measured_step(p: Any, s: tuple, y1: Any, y2: Any, u_prev: Any, dt: float
                  ) -> tuple[tuple, Any, Any]:
    return s, y1, y2


# -- Luenberger extended-state observer ---------------------------------------------------------

class LuenbergerState(NamedTuple):
    x: Any
    v: Any
    d: Any     # lumped force on the joint beyond the nominal model's k u − B_n v


def luenberger_init(p: Any, y1: Any, y2: Any) -> LuenbergerState:
    return LuenbergerState(y1 + 0.0, y2 + 0.0, y1 * 0.0)


def luenberger_step(p: Any, s: LuenbergerState, y1: Any, y2: Any, u_prev: Any,
                    dt: float) -> tuple[LuenbergerState, Any, Any]:
    x = s.x + dt * s.v
    v = p.a22 * s.v + p.a23 * s.d + p.b2 * u_prev
    e = y1 - x
    x = x + p.l1 * e
    v = v + p.l2 * e
    return LuenbergerState(x, v, s.d + p.l3 * e), y1, v


# -- Levant's robust exact differentiator -------------------------------------------------------

class LevantState(NamedTuple):
    z0: Any
    z1: Any


LEVANT_L1, LEVANT_L0 = 1.5, 1.1     # Levant (2003): λ1 = 1.5, λ0 = 1.1 for the first order


def levant_init(p: Any, y1: Any, y2: Any) -> LevantState:
    return LevantState(y1 + 0.0, y2 + 0.0)


def levant_step(p: Any, s: LevantState, y1: Any, y2: Any, u_prev: Any, dt: float
                ) -> tuple[LevantState, Any, Any]:
    sign = ops(y1)[0]
    e = s.z0 - y1
    se = sign(e)
    z0 = s.z0 + dt * (s.z1 - LEVANT_L1 * (p.accel_bound * abs(e)) ** 0.5 * se)
    z1 = s.z1 - dt * LEVANT_L0 * p.accel_bound * se
    return LevantState(z0, z1), y1, z1


KINDS = {"measured": (measured_init, measured_step), "luenberger": (luenberger_init, luenberger_step),
         "levant": (levant_init, levant_step)}
