"""The state (x1, x2) a side's estimator and law live on, from what its sensor gives: the kinds and
their coefficients (the steps are the crate's, `common/core/src/state_estimate.rs`).

The paper's estimators take a measured velocity. A real joint's sensor gives a quantised position
(and, from a drive, a velocity it differentiated itself); differencing a 2^14 encoder at 1 kHz
moves 22 °/s per count per sample, and the sliding variable of SMADO/ASMADO carries that noise
into the force value with gain κ. A state estimate in front of the estimators removes it at the
source (docs/real-sensors.md measures the choice):

- ``measured``: the measurement as is (the paper's setting; bit for bit the path without a state
  estimate).
- ``luenberger``: an extended-state observer on the nominal model, states (x, v, d) with
  M_n v̇ = k u − B_n v + d, driven by the *applied* command and corrected by the measured position;
  d absorbs contact, friction and model error so that v̂ has no bias in contact. Current-form
  (predict with u[n−1], correct with y[n]); the three poles of the error dynamics sit at
  exp(−2π f_o dt) (Ackermann's formula, computed once per parameter set).
- ``levant``: Levant's first-order robust exact differentiator of the measured position, with the
  bound L on |ẍ|; model-free.

`StateEstimateParams` holds every kind's coefficients, `luenberger_gains` places the observer's
poles, `STATE_ESTIMATE_KINDS` names the kinds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.config import STATE_ESTIMATES, Config
from common.errors import ConfigError


@dataclass(frozen=True, slots=True)
class StateEstimateParams:
    """Coefficients of every state estimate; floats, or arrays for a batch."""
    a22: Any = 1.0      # luenberger: v⁺ = a22 v + a23 d + b2 u
    a23: Any = 0.0
    b2: Any = 0.0
    l1: Any = 0.0       # luenberger: correction gains on the position innovation
    l2: Any = 0.0
    l3: Any = 0.0
    accel_bound: Any = 2000.0   # levant: L


def luenberger_gains(a22: float, a23: float, dt: float, pole: float) -> tuple[float, float, float]:
    """Gains L of the current-form observer: eig((I − L C) A) = {pole}³, C = [1 0 0]."""
    A = np.array([[1.0, dt, 0.0], [0.0, a22, a23], [0.0, 0.0, 1.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    Ca = C @ A
    obs = np.vstack([Ca, Ca @ A, Ca @ A @ A])
    phi = np.linalg.matrix_power(A - pole * np.eye(3), 3)
    L = phi @ np.linalg.solve(obs, np.array([0.0, 0.0, 1.0]))
    return float(L[0]), float(L[1]), float(L[2])


def state_estimate_params(cfg: Config, dt: float) -> StateEstimateParams:
    """The state-estimate coefficients of a configuration at control period `dt`."""
    m, n = cfg.measurement, cfg.nominal
    f = 1.0 + n.model_error
    mass, damping = n.mass * f, n.damping * f
    a22 = 1.0 - dt * damping / mass
    a23 = dt / mass
    b2 = dt * n.force_coeff / mass
    pole = math.exp(-2.0 * math.pi * m.observer_bandwidth_hz * dt)
    l1, l2, l3 = luenberger_gains(a22, a23, dt, pole)
    return StateEstimateParams(a22, a23, b2, l1, l2, l3, m.levant_accel_bound)


# -- the table ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class StateEstimateSpec:
    """One state estimate, by its name (the crate's `state_estimate::Kind`)."""
    name: str


STATE_ESTIMATE_KINDS: dict[str, StateEstimateSpec] = {k: StateEstimateSpec(k) for k in STATE_ESTIMATES}


def make_state_estimate(kind: str) -> StateEstimateSpec:
    """The state estimate called `kind`; an unknown name lists the valid ones."""
    try:
        return STATE_ESTIMATE_KINDS[kind]
    except KeyError:
        raise ConfigError(f"state estimate {kind!r} is not one of "
                          f"{', '.join(STATE_ESTIMATE_KINDS)}") from None
