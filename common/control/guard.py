"""The instability guard: a sustained saturation or oscillation of a side's command is a safe stop.

``guard_step(p, state, u) -> (state, why)`` runs once per tick on the command the side's law
asked for (before saturation). It keeps two running measures over a window of
``runtime.guard_window_s`` (first-order averages with that time constant, so the state is four
numbers and the step has no history buffer):

- the **saturated fraction**: the share of the window in which ``|u| >= u_max``;
- the **oscillation**: the RMS of the command's high-passed part (the command minus its own
  average over the window), as a fraction of ``u_max``, counted only while that part changes
  sign at least `MIN_CROSSINGS` times per window. A steady push, even a large one, has a small
  high-passed part; a contact transient is one swing; the chattering of a sliding-mode
  estimator crosses zero every tick but a few per cent of ``u_max`` high; a limit cycle of the
  coupled pair is both large and alternating.

The guard is fed the applied (saturated) command, so one wild sample cannot dominate the RMS.
`why` is "" or the reason, naming the measure, its value and the key of its threshold. The guard
arms only once a full window has passed since ``guard_init``, so start-up and the ramp-in are
judged on a full window. Pure: no clock, no I/O; it runs elementwise on numpy arrays too (the
batch simulator's sides), where `why` is not built and `guard_trips` gives the mask.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from common.config import Config


class GuardParams(NamedTuple):
    a: float                      # averaging weight per tick: dt / window
    arm_ticks: int                # ticks before the guard may trip (one window)
    u_max: float
    saturation_fraction: float    # trip when the saturated share of the window exceeds this
    oscillation_fraction: float   # trip when the oscillation measure exceeds this
    window_s: float
    enabled: bool


class GuardState(NamedTuple):
    n: Any = 0                    # ticks seen
    mean: Any = 0.0               # the command's average over the window
    sat: Any = 0.0                # saturated share of the window
    hp2: Any = 0.0                # mean square of the high-passed command
    zc: Any = 0.0                 # sign changes of the high-passed command per tick
    sign: Any = 0.0               # sign of the previous high-passed command


def guard_params(cfg: Config, dt: float | None = None) -> GuardParams:
    r = cfg.runtime
    dt = r.period_s if dt is None else dt
    w = r.guard_window_s
    return GuardParams(a=min(1.0, dt / w) if w > 0 else 1.0, arm_ticks=int(round(w / dt)) if w > 0 else 0,
                       u_max=cfg.bilateral.u_max, saturation_fraction=r.guard_saturation_fraction,
                       oscillation_fraction=r.guard_oscillation_fraction, window_s=w,
                       enabled=w > 0)


def guard_init(u0: Any = 0.0) -> GuardState:
    return GuardState(mean=u0 * 1.0)


def _sign(x: Any) -> Any:
    if isinstance(x, float):
        return math.copysign(1.0, x) if x != 0.0 else 0.0
    return np.sign(x)


def guard_update(p: GuardParams, s: GuardState, u: Any) -> GuardState:
    """The running measures after command `u`."""
    a = p.a
    mean = s.mean + a * (u - s.mean)
    hp = u - mean
    sg = _sign(hp)
    crossed = (sg * s.sign < 0) * 1.0
    sat = (abs(u) >= p.u_max) * 1.0
    return GuardState(s.n + 1, mean, s.sat + a * (sat - s.sat), s.hp2 + a * (hp * hp - s.hp2),
                      s.zc + a * (crossed - s.zc), sg)


# sign changes per window below which the high-passed command is not an oscillation: a
# sustained one shows at least two periods inside the window
MIN_CROSSINGS = 4


def oscillation(p: GuardParams, s: GuardState) -> Any:
    """RMS of the high-passed command as a fraction of u_max while it alternates (else 0)."""
    return (s.hp2 ** 0.5) / p.u_max * (s.zc / p.a >= MIN_CROSSINGS)


def guard_trips(p: GuardParams, s: GuardState) -> Any:
    """Whether the measures are past their thresholds (a bool, or a mask on arrays)."""
    armed = s.n >= p.arm_ticks
    return armed & ((s.sat > p.saturation_fraction) | (oscillation(p, s) > p.oscillation_fraction))


def guard_step(p: GuardParams, s: GuardState, u: Any) -> tuple[GuardState, str]:
    """One tick of the guard on the applied command `u` (a float, or an arm's array over its
    joints: the worst joint speaks): (state, "" or why it trips)."""
    if not p.enabled:
        return s, ""
    scalar = isinstance(u, float)
    if not scalar:
        u = np.asarray(u, dtype=float)
    s = guard_update(p, s, u)
    if s.n < p.arm_ticks:
        return s, ""
    # every tick: all joints clearly under both thresholds, said in as few numpy calls as can
    # say it (on one joint's floats, none: np.max and np.argmax on a 0-d array cost most of
    # this step); anything else, a NaN included, takes the path below that names the joint
    if scalar:
        if s.sat <= p.saturation_fraction and oscillation(p, s) <= p.oscillation_fraction:
            return s, ""
    elif s.sat.max() <= p.saturation_fraction and \
            oscillation(p, s).max() <= p.oscillation_fraction:
        return s, ""
    sat = float(np.max(s.sat))
    if sat > p.saturation_fraction:
        return s, (f"instability guard: the command was saturated (|u| >= {p.u_max:g}) "
                   f"{sat:.0%} of the last {p.window_s:g} s (runtime.guard_saturation_fraction "
                   f"{p.saturation_fraction:g})")
    osc_all = np.asarray(oscillation(p, s))
    j = int(np.argmax(osc_all))
    osc = float(osc_all.flat[j])
    if osc > p.oscillation_fraction:
        rms, zc = (float(np.asarray(v).flat[j if np.ndim(v) else 0]) for v in (s.hp2 ** 0.5, s.zc))
        return s, (f"instability guard: the command oscillates (rms {rms:.3g} = "
                   f"{osc:.2f} u_max, {zc / p.a:.0f} sign changes in the last {p.window_s:g} s; "
                   f"runtime.guard_oscillation_fraction {p.oscillation_fraction:g})")
    return s, ""
