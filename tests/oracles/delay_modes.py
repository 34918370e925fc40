"""The oracle of every delay mode (the crate's `common/core/src/coupling.rs`, each role's end in
`master.rs` and `slave.rs`): plain (16), TDPA, wave variables, delay-scheduled force filtering,
written independently of the crate on Python floats and numpy arrays alike.

A mode is three pure functions, by name in `MODES`:

- ``init(p, like) -> state``  (``like``: a float or an array giving the batch shape)
- ``aux(p, role, state) -> (a0, a1, a2)``: the mode's values of the packet of sample n
- ``command(p, role, state, local, remote, gain, dt) -> (new state, u, diag)``: the unsaturated
  command of sample n from the local packet and the newest received remote packet.

``p`` is the product's `CouplingParams`; ``role`` an oracle role (`oracles.roles`).

All three modes keep the paper's four-channel structure in common: each side adds the other
side's force value ``u_f`` and a PD on the position error. They differ in how the force channel
is made safe under delay.

- ``tdpa``: the Time Domain Passivity Approach (Ryu, Artigas) on the two force channels. Each
  force channel is a delayed two-port whose ports are (force sent, velocity received) at the
  sender and (force received, own velocity) at the receiver. The sender accumulates the energy
  that enters the channel, ``E_in = Σ max(u_f · v_remote, 0) dt``, and sends it as a cumulative
  value (a lost or late packet only makes the receiver use an older, smaller budget). The
  receiver's passivity observer compares its net output ``E_out − D`` with the newest received
  ``E_in``; its passivity controller scales the received force toward zero (never reverses it)
  until the deficit is dissipated: ``D_n = min(deficit, max(p_n, 0) dt)``. The observer is one
  sample behind (the packet of sample n carries ``E_in`` up to n − 1), so at zero delay both
  sums hold exactly the same terms and the controller never acts.
- ``wave``: Niemeyer–Slotine wave variables with wave integrals (position drift-free under loss).
  The wave channel replaces both cross channels of (16); ``u_f`` is not fed across.
- ``predict``: the delay is measured from a packet echo; the received force is low-passed with a
  cut-off scheduled on the measured round trip, and the remote velocity in the PD is blended out
  as the delay grows. At a measured one-way delay of zero the law is exactly (16).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from common.control.coupling import history_size
from oracles.ops import ops


def _like(x: Any) -> Any:
    """A zero of the shape of `x` (float or array)."""
    return 0.0 * x if type(x) is not float else 0.0


# -- tdpa ---------------------------------------------------------------------------------------

class TdpaState(NamedTuple):
    e_in: Any    # energy into the channel this side sends force into (cumulative, sent)
    e_out: Any   # energy the received force channel asked to deliver here (cumulative)
    diss: Any    # energy the passivity controller dissipated here (cumulative)


def tdpa_init(p: Any, like: Any) -> TdpaState:
    z = _like(like)
    return TdpaState(z + 0.0, z + 0.0, z + 0.0)


def tdpa_aux(p: Any, role: Any, s: TdpaState) -> tuple[Any, Any, Any]:
    return (s.e_in, 0.0, 0.0)


def tdpa_passivity_controller(f_recv: Any, v: Any, e_in_recv: Any, e_out: Any, diss: Any,
                              dt: float) -> tuple[Any, Any, Any, Any]:
    """One sample of the observer and controller at a force-receiving port.

    Returns (applied force, new E_out, new D, dissipated this sample). The deficit is measured
    before this sample's output (E_out and D up to n − 1 against the received E_in up to the
    remote's n − 1), and dissipated from this sample's output, never more than the output itself.
    """
    _, clip, select = ops(v)
    p_out = f_recv * v                           # power the received force puts into this device
    out = select(p_out > 0.0, p_out * dt, 0.0)
    deficit = e_out - diss - e_in_recv
    d = clip(deficit, 0.0, out)
    # scale the force so its power drops by d/dt: f (1 − d / (p dt)); f unchanged where d = 0
    scale = select(d > 0.0, 1.0 - d / select(out > 0.0, out, 1.0), 1.0)
    return f_recv * scale, e_out + out, diss + d, d


def tdpa_command(p: Any, role: Any, s: TdpaState, local: Any, remote: Any, gain: Any,
                 dt: float) -> tuple[TdpaState, Any, tuple]:
    select = ops(local.x2)[2]
    f, e_out, diss, _ = tdpa_passivity_controller(remote.u_f, local.x2, remote.a0, s.e_out,
                                                  s.diss, dt)
    p_in = local.u_f * remote.x2                 # power this side's force puts into its channel
    e_in = s.e_in + select(p_in > 0.0, p_in * dt, 0.0)
    u = role.half(p.law, local.x1, local.x2, remote.x1, remote.x2, f, gain)
    return TdpaState(e_in, e_out, diss), u, (remote.a0, e_out, diss)


# -- wave variables with wave integrals ---------------------------------------------------------

class WaveState(NamedTuple):
    w: Any       # outgoing wave of the previous sample (sent in the packet of this sample)
    w_int: Any   # its integral
    xsd: Any     # slave: desired position from the wave integral
    mom: Any     # slave: ∫τ_s dt
    v_int: Any   # master: the wave integral received in the previous sample


def wave_init(p: Any, like: Any) -> WaveState:
    z = _like(like)
    return WaveState(z + 0.0, z + 0.0, z + 0.0, z + 0.0, z + 0.0)


def wave_aux(p: Any, role: Any, s: WaveState) -> tuple[Any, Any, Any]:
    return (s.w, s.w_int, 0.0)


def wave_command(p: Any, role: Any, s: WaveState, local: Any, remote: Any, gain: Any,
                 dt: float) -> tuple[WaveState, Any, tuple]:
    """Each end of the wave channel is its role's own (`Role.wave_end`)."""
    return role.wave_end(p, s, local, remote, gain, dt)


# -- predict: echo-measured delay, delay-scheduled force filter ----------------------------------

class PredictState(NamedTuple):
    n: Any       # own sample counter (sent)
    echo: Any    # newest remote counter received (echoed back)
    f: Any       # filtered received force
    rtt: Any     # round trip the gains are scheduled on (samples): 2·dh + 1
    dh: Any      # smoothed one-way delay (samples); −1 until the first echo


def predict_init(p: Any, like: Any) -> PredictState:
    z = _like(like)
    return PredictState(z + 0.0, z - 1.0, z + 0.0, z + 0.0, z - 1.0)


def smoothed_delay(p: Any, dh: Any, d: Any, echoed: Any, dt: float) -> Any:
    """The delay the gains are scheduled on: each sample's measurement `d` through a first-order
    filter of time constant `delay_smoothing_s`, started at the first echoed measurement. Two
    processes see the delay jump by a sample from tick to tick (a packet lands just before or
    after the other's tick) and by several in a stall; a schedule that followed each would switch
    the force filter and the contact damping every tick. A constant delay gives the same value
    as unsmoothed; co-located (d ≡ 0) it stays 0, so zero delay is still exactly (16)."""
    select = ops(d if type(d) is not float else dh)[2]
    k = 1.0 - _exp(-dt / _maxeps(p.delay_smoothing_s))     # 1 for a time constant of 0
    started = dh >= 0.0
    new = select(started, dh + k * (d - dh), d)
    return select(echoed, new, dh)


def _maxeps(x: Any) -> Any:
    if type(x) is float:
        return max(x, 1e-12)
    import numpy as np
    return np.maximum(x, 1e-12)


def predict_aux(p: Any, role: Any, s: PredictState) -> tuple[Any, Any, Any]:
    return (s.n, s.echo, 0.0)


def measured_one_way_samples(n: Any, echo_of_own: Any) -> Any:
    """One-way delay (samples) from the echo: round trip n − echo, less the one sample the echo
    spends in the remote's state; 0 when co-located (the remote echoes the previous sample).

    Never negative: two processes start their counters at different times, so for the first
    round trip the echo may be of a counter value not yet passed here."""
    d = 0.5 * (n - echo_of_own - 1.0)
    return d if type(d) is float and d > 0.0 else (0.0 if type(d) is float else _maximum0(d))


def _maximum0(x: Any) -> Any:
    import numpy as np
    return np.maximum(x, 0.0)


def predict_command(p: Any, role: Any, s: PredictState, local: Any, remote: Any, gain: Any,
                    dt: float) -> tuple[PredictState, Any, tuple]:
    _, clip, select = ops(local.x2)
    echoed = remote.a1 >= 0.0
    dh = smoothed_delay(p, s.dh, measured_one_way_samples(s.n, remote.a1), echoed, dt)
    d = select(echoed, dh, p.assumed_delay_ms * 1e-3 / dt)   # nothing echoed yet: assumed
    delayed = d > 0.25
    rtt_s = (2.0 * d + 1.0) * dt
    # first-order low-pass, cut-off ω_c = c / RTT (rad/s); exact pass-through at zero delay
    a = 1.0 - _exp(-p.predict_cutoff_factor * dt / rtt_s)
    f = select(delayed, s.f + a * (remote.u_f - s.f), remote.u_f)
    # remote velocity in the PD: weight 1 at zero delay, fading as the delay grows (the local
    # velocity keeps its damping k_d, so the PD tends to a delayed spring plus a local damper)
    wv = select(delayed, 1.0 / (1.0 + rtt_s / p.predict_velocity_delay_s), 1.0)
    u = role.half(p.law, local.x1, local.x2, remote.x1, wv * remote.x2, f, gain)
    z = 0.0 * f
    return PredictState(s.n + 1.0, remote.a0 + 0.0, f, 2.0 * d + 1.0, dh), u, (z, z, z)


def _exp(x: Any) -> Any:
    if type(x) is float:
        return math.exp(x)
    import numpy as np
    return np.exp(x)


# -- filtered_tdpa: predict's delay-scheduled force filter, then TDPA's passivity controller ------

class FilteredTdpaState(NamedTuple):
    pr: PredictState
    td: TdpaState


def filtered_tdpa_init(p: Any, like: Any) -> FilteredTdpaState:
    return FilteredTdpaState(predict_init(p, like), tdpa_init(p, like))


def filtered_tdpa_aux(p: Any, role: Any, s: FilteredTdpaState) -> tuple[Any, Any, Any]:
    return (s.pr.n, s.pr.echo, s.td.e_in)


def filtered_tdpa_command(p: Any, role: Any, s: FilteredTdpaState, local: Any, remote: Any,
                          gain: Any, dt: float) -> tuple[FilteredTdpaState, Any, tuple]:
    """The received force is filtered (predict), then passed through TDPA's controller; the
    filter is part of the channel, so the energy that enters it is the unfiltered one."""
    select = ops(local.x2)[2]
    pr, _, _ = predict_command(p, role, s.pr, local, remote, gain, dt)
    f, e_out, diss, _ = tdpa_passivity_controller(pr.f, local.x2, remote.a2, s.td.e_out,
                                                  s.td.diss, dt)
    p_in = local.u_f * remote.x2
    e_in = s.td.e_in + select(p_in > 0.0, p_in * dt, 0.0)
    d = 0.5 * (pr.rtt - 1.0)
    wv = select(d > 0.25, 1.0 / (1.0 + pr.rtt * dt / p.predict_velocity_delay_s), 1.0)
    u = role.half(p.law, local.x1, local.x2, remote.x1, wv * remote.x2, f, gain)
    return FilteredTdpaState(pr, TdpaState(e_in, e_out, diss)), u, (remote.a2 + 0.0, e_out, diss)


# -- matched: delay-matched position error on the master, filtered_tdpa's force channel ----------

class History(NamedTuple):
    """A ring of a side's own recent (x1, x2), indexed by sample counter: a tuple of floats for
    one joint, a (size, joints) array for several (copied on write: the state stays pure)."""
    x1: Any
    x2: Any


def history_init(size: int, like: Any) -> History:
    if type(like) is float:
        z = (0.0,) * size
        return History(z, z)
    import numpy as np
    z = np.zeros((size,) + np.shape(like))
    return History(z, z.copy())


def ring_put(ring: Any, n: Any, x: Any) -> Any:
    if type(ring) is tuple:
        i = int(n) % len(ring)
        return ring[:i] + (x,) + ring[i + 1:]
    import numpy as np
    out = ring.copy()
    cols = np.arange(ring.shape[1])
    out[(np.asarray(n, dtype=np.int64) % ring.shape[0]) + 0 * cols, cols] = x
    return out


def ring_get(ring: Any, k: Any) -> Any:
    if type(ring) is tuple:
        return ring[int(k) % len(ring)]
    import numpy as np
    cols = np.arange(ring.shape[1])
    return ring[(np.asarray(k, dtype=np.int64) % ring.shape[0]) + 0 * cols, cols]


def history_lookup(h: History, n: Any, k: Any, x1_now: Any, x2_now: Any) -> tuple[Any, Any]:
    """Own (x1, x2) of sample k, with the ring already holding sample n: the current values for
    k ≥ n (or no echo yet), the oldest kept sample for k older than the ring."""
    import numpy as np
    _, clip, select = ops(x1_now)
    size = len(h.x1)
    kk = clip(k, n - (size - 1), n)
    x1 = ring_get(h.x1, kk)
    x2 = ring_get(h.x2, kk)
    floats = type(k) is float and type(n) is float
    now = (k >= n or k < 0.0) if floats else (np.asarray(k >= n) | np.asarray(k < 0.0))
    return select(now, x1_now, x1), select(now, x2_now, x2)


class MatchedState(NamedTuple):
    ft: FilteredTdpaState
    hist: History


def matched_init(p: Any, like: Any) -> MatchedState:
    return MatchedState(filtered_tdpa_init(p, like), history_init(history_size(p), like))


def matched_aux(p: Any, role: Any, s: MatchedState) -> tuple[Any, Any, Any]:
    return filtered_tdpa_aux(p, role, s.ft)


def matched_command(p: Any, role: Any, s: MatchedState, local: Any, remote: Any, gain: Any,
                    dt: float) -> tuple[MatchedState, Any, tuple]:
    """filtered_tdpa's force channel (its own cut-off per side); each role chooses the own state
    its PD compares the received one with (`Role.matched_reference`: the master's of the sample
    the slave was answering, the slave's of now) and what it adds to the received force
    (`Role.matched_force`: the master's contact damping). Neither side fades the remote
    velocity. At zero delay the law is exactly (16)."""
    select = ops(local.x2)[2]
    ft = s.ft
    hist, x1_ref, x2_ref, factor = role.matched_reference(p, s.hist, ft.pr.n, local, remote)
    pr, _, _ = predict_command(_with_cutoff(p, factor), role, ft.pr, local, remote, gain, dt)
    f, e_out, diss, _ = tdpa_passivity_controller(pr.f, local.x2, remote.a2, ft.td.e_out,
                                                  ft.td.diss, dt)
    p_in = local.u_f * remote.x2
    e_in = ft.td.e_in + select(p_in > 0.0, p_in * dt, 0.0)
    f = role.matched_force(p, f, pr.rtt, local)
    u = role.half(p.law, x1_ref, x2_ref, remote.x1, remote.x2, f, gain)
    new = MatchedState(FilteredTdpaState(pr, TdpaState(e_in, e_out, diss)), hist)
    return new, u, (remote.a2 + 0.0, e_out, diss)


class _Cutoff(NamedTuple):
    assumed_delay_ms: Any
    predict_cutoff_factor: Any
    predict_velocity_delay_s: Any
    delay_smoothing_s: Any
    law: Any


def _with_cutoff(p: Any, factor: Any) -> _Cutoff:
    """The few fields predict_command reads, with another cut-off factor."""
    return _Cutoff(p.assumed_delay_ms, factor, p.predict_velocity_delay_s, p.delay_smoothing_s,
                   p.law)


# -- plain: the paper's (16) ---------------------------------------------------------------------

def plain_init(p: Any, like: Any) -> tuple:
    return ()


def plain_aux(p: Any, role: Any, s: tuple) -> tuple[Any, Any, Any]:
    return (0.0, 0.0, 0.0)


def plain_command(p: Any, role: Any, s: tuple, local: Any, remote: Any, gain: Any,
                  dt: float) -> tuple[tuple, Any, tuple]:
    u = role.half(p.law, local.x1, local.x2, remote.x1, remote.x2, remote.u_f, gain)
    return s, u, (0.0, 0.0, 0.0)


class Mode(NamedTuple):
    init: Any
    aux: Any
    command: Any


MODES: dict[str, Mode] = {
    "plain": Mode(plain_init, plain_aux, plain_command),
    "tdpa": Mode(tdpa_init, tdpa_aux, tdpa_command),
    "wave": Mode(wave_init, wave_aux, wave_command),
    "predict": Mode(predict_init, predict_aux, predict_command),
    "filtered_tdpa": Mode(filtered_tdpa_init, filtered_tdpa_aux, filtered_tdpa_command),
    "matched": Mode(matched_init, matched_aux, matched_command),
}
