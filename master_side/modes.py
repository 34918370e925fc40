"""The master's end of the delay modes that are not symmetric (wave, matched)."""

from __future__ import annotations

from typing import Any

from common.control.delay_modes import History, WaveState, history_lookup, one_value, ring_put
from common.control.ops import ops


def wave_master_port(b: Any, x2: Any, v_in: Any) -> tuple[Any, Any]:
    """Master end: (force the channel puts on the master, outgoing wave).

    τ = b ẋ − √(2b) v,  u = (b ẋ + τ)/√(2b) = √(2b) ẋ − v; the device feels −τ.
    Power into the channel ẋ τ = (u² − v²)/2 exactly.
    """
    r = (2.0 * b) ** 0.5
    tau = b * x2 - r * v_in
    return tau, r * x2 - v_in


def wave_end(p: Any, s: WaveState, local: Any, remote: Any, gain: Any, dt: float
             ) -> tuple[WaveState, Any, tuple]:
    b = p.wave_impedance
    r = (2.0 * b) ** 0.5
    # the incoming wave is the received integral's increment, not the wave sent beside it: the
    # force then returns exactly what the integral U = √(2b) x − V the slave gets has taken in
    # (a wave and an integral computed a sample apart let the channel make energy, a limit
    # cycle at zero delay); after lost packets the increment carries the whole gap's wave
    v_in = (remote.a1 - s.v_int) / dt
    tau, w = wave_master_port(b, local.x2, v_in)
    w_int = r * local.x1 - remote.a1              # U = √(2b) x − V, drift-free
    u = -gain * tau / p.law.force_coeff
    e = (local.x2 * tau) * dt                     # energy into the channel this sample
    return WaveState(w, w_int, s.xsd, s.mom, remote.a1 + 0.0), u, (e, 0.0 * e, 0.0 * e)


def matched_reference(p: Any, hist: History, n: Any, local: Any, remote: Any) -> tuple:
    """The master's OWN state of the sample the slave was answering (its echo + 1), so the PD
    reacts to tracking error only, not to the transport lag 2·v·d."""
    hist = History(ring_put(hist.x1, n, local.x1), ring_put(hist.x2, n, local.x2))
    x1_ref, x2_ref = history_lookup(hist, n, remote.a1 + 1.0, local.x1, local.x2)
    return hist, x1_ref, x2_ref, p.matched_master_cutoff_factor


def matched_force(p: Any, f: Any, rtt: Any, local: Any) -> Any:
    """Contact damping: in contact the slave's force would change by −K̂ per degree the master
    moves, and the master only hears of it one round trip later; the low-frequency part of that
    prediction, −K̂ · RTT · v_m, is a local damper (no delay in its loop), capped for the
    discrete-time loop. Zero at zero delay (the measured round trip is then not used)."""
    _, clip, select = ops(local.x2)
    if type(rtt) is not float:
        r = one_value(rtt)          # an arm's joints share their round trip: one number
        if r is not None:
            if not r > 1.5:
                return 1.0 * f       # a copy, as select gives
            rtt = r
    contact = clip(-f / p.matched_contact_force, 0.0, 1.0)
    damp = clip(p.matched_env_stiffness * (rtt * p.dt), 0.0, p.matched_damping_max)
    return select(rtt > 1.5, f - contact * damp * local.x2, f)
