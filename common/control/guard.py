"""The instability guard: a sustained saturation or oscillation of a side's command is a safe stop.

``guard_step(p, state, u) -> (state, why)`` runs once per tick on the command the side's law
asked for (before saturation). It keeps two running measures over a window of
``runtime.guard_window_s`` (first-order averages with that time constant, so the state is four
numbers and the step has no history buffer):

- the **saturated fraction**: the share of the window in which ``|u| >= u_max``;
- the **oscillation**: the RMS of the command's high-passed part (the command minus its own
  average over the window), as a fraction of ``u_max``, counted only while that part changes
  sign at least 4 times per window (the crate's `MIN_CROSSINGS`). A steady push, even a large
  one, has a small high-passed part; a contact transient is one swing; the chattering of a
  sliding-mode estimator crosses zero every tick but a few per cent of ``u_max`` high; a limit
  cycle of the coupled pair is both large and alternating.

The guard is fed the applied (saturated) command, so one wild sample cannot dominate the RMS.
`why` is "" or the reason, naming the measure, its value and the key of its threshold. The guard
arms only once a full window has passed since ``guard_init``, so start-up and the ramp-in are
judged on a full window. Pure: no clock, no I/O; the measures are the crate's
(common/core/src/guard.rs), on floats or elementwise on numpy arrays (an arm's joints, a batch
of runs); the reason, text, is built here on a trip only, with the measure's figure it names.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from common import _core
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


_new = tuple.__new__


def guard_init(u0: Any = 0.0) -> GuardState:
    return GuardState(mean=u0 * 1.0)


def _measures(p: GuardParams, s: GuardState, u: Any) -> tuple[GuardState, bool]:
    """The crate's tick (common/core/src/guard.rs): the measures after `u`, and whether they
    trip. Arrays of any shape run elementwise (flattened across the call)."""
    n = s.n + 1
    if type(u) is float:        # one joint, every tick of a side: its params are the first five
        m, tripped = _core.guard_step(p[:5], n, s[1:], u)
        return _new(GuardState, (n, *m)), tripped
    shape = None
    if not isinstance(u, float):
        u = np.asarray(u, dtype=float)
        shape = u.shape
        if u.ndim != 1:
            u = u.ravel()
            s = s._replace(**{k: np.ravel(np.broadcast_to(getattr(s, k), shape))
                              for k in GuardState._fields[1:]})
    m, tripped = _core.guard_step((p.a, p.arm_ticks, p.u_max, p.saturation_fraction,
                                   p.oscillation_fraction), n, s[1:], u)
    if shape is not None and len(shape) != 1:
        m = tuple(np.reshape(v, shape) for v in m)
    return GuardState(n, *m), tripped


def guard_update(p: GuardParams, s: GuardState, u: Any) -> GuardState:
    """The running measures after command `u`."""
    return _measures(p, s, u)[0]


def oscillation(p: GuardParams, s: GuardState) -> Any:
    """RMS of the high-passed command as a fraction of u_max while it alternates (else 0): the
    crate's measure (`guard::oscillation`), the figure a trip's reason names."""
    return _core.guard_oscillation(p.a, p.u_max, s.hp2, s.zc)


def guard_step(p: GuardParams, s: GuardState, u: Any) -> tuple[GuardState, str]:
    """One tick of the guard on the applied command `u` (a float, or an arm's array over its
    joints): (state, "" or why it trips). A measure that is not a number (a NaN command got
    into the running averages, where it stays) is a trip of its own, armed or not: it says
    nothing about the window, and compared with a threshold it would pass as under it."""
    if not p.enabled:
        return s, ""
    s, tripped = _measures(p, s, u)
    if not tripped:
        return s, ""
    return s, _reasons(p, s, armed=s.n >= p.arm_ticks)


def guard_core(p: GuardParams) -> tuple | None:
    """The parameters the crate's tick runs the guard with (`common._core.Tick`), or None for
    a guard that is off."""
    return (p.a, p.arm_ticks, p.u_max, p.saturation_fraction, p.oscillation_fraction) if p.enabled else None


def guard_reasons(p: GuardParams, values: tuple) -> str:
    """Why the crate's tick tripped the guard, from its state's values (`GuardState.values()`
    of `common._core`: this module's `GuardState` fields), as `guard_step` says it."""
    s = GuardState(*values)
    return _reasons(p, s, armed=s.n >= p.arm_ticks)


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
