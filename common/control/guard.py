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
    """Whether the measures are past their thresholds, or not a number (armed or not, as in
    `guard_step`): a bool, or a mask on arrays."""
    armed = s.n >= p.arm_ticks
    osc = oscillation(p, s)
    return (armed & ((s.sat > p.saturation_fraction) | (osc > p.oscillation_fraction))) | (osc != osc)


def guard_step(p: GuardParams, s: GuardState, u: Any) -> tuple[GuardState, str]:
    """One tick of the guard on the applied command `u` (a float, or an arm's array over its
    joints): (state, "" or why it trips). A measure that is not a number (a NaN command got
    into the running averages, where it stays) is a trip of its own, armed or not: it says
    nothing about the window, and compared with a threshold it would pass as under it."""
    if not p.enabled:
        return s, ""
    scalar = isinstance(u, float)
    if not scalar:
        u = np.asarray(u, dtype=float)
    s = guard_update(p, s, u)
    if s.n < p.arm_ticks:
        # hp2 is NaN whenever sat is (both average every command); on one joint's floats a
        # NaN is the only value unequal to itself
        if scalar:
            if s.hp2 == s.hp2:
                return s, ""
        elif not np.isnan(s.hp2.sum()):
            return s, ""
        return s, _reasons(p, s, armed=False)
    # every tick: all joints clearly under both thresholds, said in as few numpy calls as can
    # say it (on one joint's floats, none: np.max and np.argmax on a 0-d array cost most of
    # this step); anything else, a NaN included (max and comparisons pass it on as NaN, and
    # NaN <= x is false), takes the path below that names the joint
    if scalar:
        if s.sat <= p.saturation_fraction and oscillation(p, s) <= p.oscillation_fraction:
            return s, ""
    elif s.sat.max() <= p.saturation_fraction and \
            oscillation(p, s).max() <= p.oscillation_fraction:
        return s, ""
    return s, _reasons(p, s, armed=True)


def _reasons(p: GuardParams, s: GuardState, armed: bool) -> str:
    """Every trip of this tick, joined: the joints whose measures are not a number first, then
    the worst finite joint's saturation or oscillation (so a NaN joint never hides another
    joint's trip). On an arm each names its joint; a one-joint side says what it always did."""
    sat_all = np.atleast_1d(np.asarray(s.sat, dtype=float))
    osc_all = np.atleast_1d(np.asarray(oscillation(p, s), dtype=float))
    sat_all, osc_all = np.broadcast_arrays(sat_all, osc_all)
    arm = sat_all.size > 1
    at = (lambda j: f" (joint {j})") if arm else (lambda j: "")
    nan = np.isnan(sat_all) | np.isnan(osc_all)
    why = [f"instability guard: joint {j}'s measures are not a number (a non-finite command)"
           if arm else "instability guard: the measures are not a number (a non-finite command)"
           for j in np.flatnonzero(nan).tolist()]
    if armed:
        sat_f = np.where(nan, -np.inf, sat_all)
        j = int(np.argmax(sat_f))
        sat = float(sat_f[j])
        if sat > p.saturation_fraction:
            why.append(f"instability guard{at(j)}: the command was saturated (|u| >= {p.u_max:g}) "
                       f"{sat:.0%} of the last {p.window_s:g} s (runtime.guard_saturation_fraction "
                       f"{p.saturation_fraction:g})")
        else:
            osc_f = np.where(nan, -np.inf, osc_all)
            j = int(np.argmax(osc_f))
            osc = float(osc_f[j])
            if osc > p.oscillation_fraction:
                rms, zc = (float(np.broadcast_to(np.asarray(v, dtype=float), sat_all.shape)[j])
                           for v in (s.hp2 ** 0.5, s.zc))
                why.append(f"instability guard{at(j)}: the command oscillates (rms {rms:.3g} = "
                           f"{osc:.2f} u_max, {zc / p.a:.0f} sign changes in the last "
                           f"{p.window_s:g} s; runtime.guard_oscillation_fraction "
                           f"{p.oscillation_fraction:g})")
    return "; ".join(why)
