"""Identification of one motor's inertia, viscous and Coulomb friction (pure parts).

The excitation is a relay on the torque, `relay_step`: full torque one way until the joint
would overrun its angle bound (a stopping distance from the acceleration it has shown) or
reaches its speed bound, then the other way, cycling through a few torque levels so the
velocity sweeps a range and viscous and Coulomb friction can be told apart. It bounds the
motion by itself for any inertia; the command adds the hard bounds around it.

The fit, `fit`, is least squares on the model τ = J·ω̇ + b·ω + c·sign(ω) integrated over short
windows: ∫τ dt = J·Δω + b·Δθ + c·∫sign(ω) dt. The integrated form needs no differentiated
velocity; Δθ is the measured position change, so b rests on the encoder, not the (coarser)
velocity field; the torque integral is exact for the piecewise-constant commands; and a zero
crossing of ω inside a sample interval is placed by linear interpolation.
Everything here is in SI at the joint as the controller sees it (rad, rad/s, N·m, signs of the
controller's sense).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class RelayParams:
    torque_nm: float             # the largest torque level
    angle_rad: float             # turn around before the stopping point passes this
    speed_rad_s: float           # turn around at this speed
    levels: tuple[float, ...] = (1.0, 0.6, 0.3)
    offset_nm: float = 0.0       # levels are offset + (torque − offset) · level: all beat this
    min_phase_s: float = 0.02    # shortest phase an acceleration is estimated from

    def torque_of(self, level: int) -> float:
        return self.offset_nm + (self.torque_nm - self.offset_nm) * self.levels[level]


@dataclass(frozen=True)
class RelayState:
    sign: float = 1.0
    level: int = 0
    t0: float = 0.0
    v0: float = 0.0
    accel_per_level: float = 0.0  # rad/s² per N·m seen in the last full phase (0: none)
    flips: int = 0


def relay_step(st: RelayState, p: RelayParams, t: float, x: float, v: float
               ) -> tuple[RelayState, float]:
    """(new state, torque N·m) for the joint at x (rad from the start), v (rad/s) at time t."""
    n = len(p.levels)
    lvl, nxt = p.torque_of(st.level), p.torque_of((st.level + 1) % n)
    dt = t - st.t0
    a_now = abs(v - st.v0) / dt if dt >= p.min_phase_s else 0.0
    a_per = a_now / lvl if a_now > 0 else st.accel_per_level
    flip = False
    if st.sign * v > 0:
        if st.sign * v >= p.speed_rad_s:
            flip = True
        elif a_per > 0:
            # braking at the next level; a higher next level is not counted on (its share of
            # friction is smaller than this phase's): stops early, never late
            a_brake = a_per * min(nxt, lvl)
            flip = st.sign * x + v * v / (2.0 * a_brake) >= p.angle_rad
        else:
            flip = st.sign * x >= 0.5 * p.angle_rad
    if flip:
        st = RelayState(-st.sign, (st.level + 1) % n, t, v,
                        a_now / lvl if a_now > 0 else st.accel_per_level, st.flips + 1)
        lvl = p.torque_of(st.level)
    return st, st.sign * lvl


@dataclass(frozen=True)
class Fit:
    inertia_kg_m2: float
    damping_nm_s_rad: float
    coulomb_nm: float
    fit_rms_nm: float            # residual of the window torques, RMS (N·m), windows used
    windows: int                 # windows used (those with a hole or an outlier residual not)


def torque_integral(t_cmd: np.ndarray, tau: np.ndarray, t: np.ndarray) -> np.ndarray:
    """∫τ from t_cmd[0] to each t, τ[k] held from t_cmd[k] to t_cmd[k + 1]."""
    cum = np.concatenate(([0.0], np.cumsum(tau[:-1] * np.diff(t_cmd))))
    k = np.clip(np.searchsorted(t_cmd, t, side="right") - 1, 0, len(t_cmd) - 1)
    return cum[k] + tau[k] * (t - t_cmd[k])


def sign_integral(t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """∫sign(ω) dt from t[0] to each t, ω linear between samples."""
    dt = np.diff(t)
    a, b = v[:-1], v[1:]
    cross = a * b < 0
    frac = np.where(cross, a / np.where(cross, a - b, 1.0), 0.0)
    same = np.sign(a + b) * dt
    split = np.sign(a) * frac * dt + np.sign(b) * (1.0 - frac) * dt
    seg = np.where(cross, split, same)
    return np.concatenate(([0.0], np.cumsum(seg)))


def fit(t_cmd, tau, t, x, v, window_s: float = 0.05, smooth: int = 5) -> Fit:
    """Least-squares J, b, c from commands (t_cmd, tau) and states (t, x, v), all arrays."""
    t_cmd, tau = np.asarray(t_cmd, float), np.asarray(tau, float)
    t, x, v = np.asarray(t, float), np.asarray(x, float), np.asarray(v, float)
    keep = (t >= t_cmd[0]) & (t <= t_cmd[-1])
    t, x, v = t[keep], x[keep], v[keep]
    if len(t) < 10:
        raise ValueError(f"too few samples to fit ({len(t)})")
    F = torque_integral(t_cmd, tau, t)
    G = sign_integral(t, v)
    edges = [0]
    for i in range(1, len(t)):
        if t[i] - t[edges[-1]] >= window_s:
            edges.append(i)
    e = np.asarray(edges)
    if len(e) < 4:
        raise ValueError(f"too few windows to fit ({len(e) - 1}); run longer")
    # each window edge is the mean over `smooth` samples around it: the model is linear in
    # v, x, G and F, so the averaged equation is as exact, and the quantisation noise of the
    # velocity field (MIT: 12 bits) falls by √smooth
    k = smooth // 2
    e = e[(e >= k) & (e < len(t) - k)]
    if len(e) < 4:
        raise ValueError(f"too few windows to fit ({len(e) - 1}); run longer")

    def edge(q: np.ndarray) -> np.ndarray:
        c = np.concatenate(([0.0], np.cumsum(q)))
        return (c[e + k + 1] - c[e - k]) / (2 * k + 1)

    A = np.column_stack((np.diff(edge(v)), np.diff(edge(x)), np.diff(edge(G))))
    y = np.diff(edge(F))
    w = np.diff(edge(t))
    # a window with a hole in its samples (a stalled bus or host) is not the same motion as
    # its torque integral: left out, and then any window whose residual is an outlier
    gaps = np.array([np.max(np.diff(t[a:b + 1])) for a, b in zip(e[:-1], e[1:])])
    use = gaps <= max(10.0 * float(np.median(np.diff(t))), 0.005)
    scale = np.maximum(np.abs(A).max(axis=0), 1e-12)
    for _ in range(3):
        if use.sum() < 4:
            raise ValueError(f"too few usable windows to fit ({int(use.sum())})")
        theta, *_ = np.linalg.lstsq(A[use] / scale, y[use], rcond=None)
        theta = theta / scale
        r = (y - A @ theta) / w
        mad = 1.4826 * float(np.median(np.abs(r[use] - np.median(r[use]))))
        keep_now = np.abs(r) <= max(4.0 * mad, 1e-9 * float(np.max(np.abs(y / w))))
        if np.array_equal(keep_now & use, use):
            break
        use = use & keep_now
    rms = float(np.sqrt(np.mean(r[use] ** 2)))
    return Fit(float(theta[0]), float(theta[1]), float(theta[2]), rms, int(use.sum()))


@dataclass(frozen=True)
class Probe:
    """What a slow torque ramp from rest shows: the torque at which the joint broke away (a
    Coulomb estimate) and the inertia from the impulse beyond it, ∫(τ − τ_break) dt / ω."""
    breakaway_nm: float
    inertia_kg_m2: float


def probe_estimate(t_cmd, tau, t, v, moving_rad_s: float) -> Probe:
    t_cmd, tau = np.asarray(t_cmd, float), np.asarray(tau, float)
    t, v = np.asarray(t, float), np.asarray(v, float)
    moving = np.nonzero(np.abs(v) > moving_rad_s)[0]
    if not len(moving):
        raise ValueError("the joint did not move under the probe ramp")
    i0 = moving[0]
    k0 = max(0, np.searchsorted(t_cmd, t[i0], side="right") - 1)
    brk = abs(float(tau[k0]))
    span = (t >= t[i0])
    tt, vv = t[span], v[span]
    if len(tt) < 3 or abs(vv[-1] - vv[0]) <= 0:
        return Probe(brk, 0.0)
    imp = torque_integral(t_cmd, np.abs(tau) - brk, np.array([tt[0], tt[-1]]))
    return Probe(brk, max(0.0, float((imp[1] - imp[0]) / abs(vv[-1] - vv[0]))))


def main_pass(probe: Probe, p: RelayParams, accel_time_s: float, torque_max_nm: float
              ) -> RelayParams:
    """The relay of the main pass: its lowest level beats the breakaway torque, its top level
    reaches the speed bound in about `accel_time_s` (so each phase has many samples), never
    above `torque_max_nm`."""
    offset = min(1.2 * probe.breakaway_nm, 0.8 * torque_max_nm)
    want = offset + probe.inertia_kg_m2 * p.speed_rad_s / accel_time_s
    top = float(min(torque_max_nm, max(want, offset + 0.02 * torque_max_nm)))
    return replace(p, torque_nm=top, offset_nm=offset)


