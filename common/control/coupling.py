"""One side's half of the bilateral coupling: the delay modes' table, their parameters.

What a side sends each sample is a `Packet`: its measured position and velocity, its force value
``u_f`` and three mode-specific values ``aux`` (cumulative energies, wave variables, ...). Every
field of the packet of sample n is known from the state at n alone, so at zero delay each side
can use the other's packet of the same sample, as in the paper's single-computer experiment.

The modes (config ``bilateral.delay_mode``) are the crate's (`common/core/src/coupling.rs`,
each role's end of the asymmetric ones in `master.rs` and `slave.rs`): ``plain`` is the paper's
(16); ``tdpa``, ``wave``, ``predict``, ``filtered_tdpa`` and ``matched`` are delay-robust
(docs/delay-modes.md). `MODES` names them with what their packet's ``aux`` values hold;
`CouplingParams` holds every mode's parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.config import DELAY_MODES, Config
from common.errors import ConfigError
from common.control.law import LawParams, law_params


DIAG_NAMES = ("energy_in", "energy_out", "dissipated")


@dataclass(frozen=True, slots=True)
class CouplingParams:
    """Parameters of every delay mode; floats, or arrays of the batch's shape."""
    law: LawParams
    dt: float
    assumed_delay_ms: Any = 0.0          # predict: one-way delay until the echo measures it
    wave_impedance: Any = 0.5            # wave: b
    predict_cutoff_factor: Any = 2.0     # predict: ω_c = factor / round trip
    predict_velocity_delay_s: Any = 0.004
    delay_smoothing_s: Any = 0.2         # predict & co: time constant of the scheduled delay
    matched_history_ms: float = 500.0    # matched: how far back the master keeps its own states
    matched_master_cutoff_factor: Any = 2.0   # matched: cut-off factor of the force the master gets
    matched_slave_cutoff_factor: Any = 2.0    # matched: ... of the force the slave gets
    matched_env_stiffness: Any = 200.0        # matched: K̂ of the master's contact damping K̂·RTT
    matched_damping_max: Any = 3.0            # matched: cap on that damping (per deg/s)
    matched_contact_force: Any = 0.5          # matched: force at which the prediction is fully on


_EXTRA = ("assumed_delay_ms", "wave_impedance", "predict_cutoff_factor", "predict_velocity_delay_s",
          "delay_smoothing_s",
          "matched_history_ms", "matched_master_cutoff_factor", "matched_slave_cutoff_factor",
          "matched_env_stiffness", "matched_damping_max", "matched_contact_force")


def coupling_params(cfg: Config, dt: float | None = None) -> CouplingParams:
    """The coupling's parameters; `dt` is the control period (default: the simulator's)."""
    b = cfg.bilateral
    return CouplingParams(law=law_params(cfg), dt=cfg.sim.dt_s if dt is None else dt,
                          **{k: getattr(b, k) for k in _EXTRA})


def stack_coupling_params(cps: list[CouplingParams], law: LawParams, dt: float) -> CouplingParams:
    """One parameter set for a batch (law already stacked): equal fields stay floats."""
    kw = {}
    for k in _EXTRA:
        vals = [getattr(c, k) for c in cps]
        kw[k] = vals[0] if all(v == vals[0] for v in vals) else np.asarray(vals, dtype=float)
    return CouplingParams(law=law, dt=dt, **kw)


def history_size(p: Any) -> int:
    """Samples of the master's own states the matched mode keeps (`matched_history_ms`)."""
    hist_ms = p.matched_history_ms if type(p.matched_history_ms) is float else max(p.matched_history_ms)
    return max(2, int(math.ceil(hist_ms * 1e-3 / p.dt)) + 1)


@dataclass(frozen=True)
class ModeSpec:
    name: str
    aux_names: tuple[str, str, str]     # what the packet's a0, a1, a2 hold in this mode


MODES: dict[str, ModeSpec] = {m.name: m for m in (
    ModeSpec("plain", ("", "", "")),
    ModeSpec("tdpa", ("energy_in", "", "")),
    ModeSpec("wave", ("wave", "wave_integral", "")),
    ModeSpec("predict", ("sample", "echo", "")),
    ModeSpec("filtered_tdpa", ("sample", "echo", "energy_in")),
    ModeSpec("matched", ("sample", "echo", "energy_in")),
)}
assert set(MODES) == set(DELAY_MODES)


def resolve_mode(cfg: Config, networked: bool) -> str:
    """The delay mode that runs: ``auto`` is the robust mode over a network (the two processes,
    or a simulated link with delay or jitter), and the paper's plain law when co-located."""
    b = cfg.bilateral
    if b.delay_mode != "auto":
        return b.delay_mode
    lk = cfg.link
    delayed = any(ch.delay_ms > 0 or ch.jitter_ms > 0 for ch in (lk.m2s, lk.s2m))
    return b.robust_mode if (networked or delayed) else "plain"


def make_mode(name: str) -> ModeSpec:
    """The delay mode called `name`; an unknown one lists the valid ones."""
    if name not in MODES:
        raise ConfigError(f"bilateral.delay_mode {name!r} is not one of {', '.join(MODES)}")
    return MODES[name]
