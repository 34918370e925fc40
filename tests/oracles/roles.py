"""The oracle of each role's half (the crate's `common/core/src/master.rs` and `slave.rs`): its
line of (16), its safe behaviour, its end of the wave channel and of the matched mode, written
independently of the crate; `MASTER` and `SLAVE` hand them to the oracle side step and delay
modes (`oracles.side`, `oracles.delay_modes`), `ROLES` by name.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from oracles.delay_modes import History, WaveState, history_lookup, ring_put
from oracles.ops import ops


def saturate(u: Any, u_max: Any) -> Any:
    """Clip the command to ±u_max (float or array)."""
    if type(u) is float:
        return -u_max if u < -u_max else (u_max if u > u_max else u)
    import numpy as np
    return np.minimum(np.maximum(u, -u_max), u_max)


def master_command(p: Any, x1: Any, x2: Any, x1_remote: Any, x2_remote: Any,
                   uf_remote: Any, gain: Any = 1.0) -> Any:
    """Master half of (16): the slave's force fed back, minus PD on the error (unsaturated)."""
    e = x1 - x1_remote
    ed = x2 - x2_remote
    return gain * (uf_remote - p.kp * e - p.kd * ed) / p.force_coeff


def slave_command(p: Any, x1: Any, x2: Any, x1_remote: Any, x2_remote: Any,
                  uf_remote: Any, gain: Any = 1.0) -> Any:
    """Slave half of (16): the operator's force fed forward, plus PD toward the master."""
    e = x1_remote - x1
    ed = x2_remote - x2
    return gain * (uf_remote + p.kp * e + p.kd * ed) / p.force_coeff


def master_safe(p: Any, x1: Any, x2: Any, hold_x: Any) -> Any:
    """Safe mode: no force channel, local damping only."""
    return -p.safe_damping * x2


def slave_safe(p: Any, x1: Any, x2: Any, hold_x: Any) -> Any:
    """Safe mode: hold the position it had when the link went, with damping."""
    return p.hold_stiffness * (hold_x - x1) - p.safe_damping * x2


def wave_master_port(b: Any, x2: Any, v_in: Any) -> tuple[Any, Any]:
    """Master end: (force the channel puts on the master, outgoing wave).

    τ = b ẋ − √(2b) v,  u = (b ẋ + τ)/√(2b) = √(2b) ẋ − v; the device feels −τ.
    Power into the channel ẋ τ = (u² − v²)/2 exactly.
    """
    r = (2.0 * b) ** 0.5
    tau = b * x2 - r * v_in
    return tau, r * x2 - v_in


def master_wave_end(p: Any, s: WaveState, local: Any, remote: Any, gain: Any, dt: float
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


def master_matched_reference(p: Any, hist: History, n: Any, local: Any, remote: Any) -> tuple:
    """The master's OWN state of the sample the slave was answering (its echo + 1), so the PD
    reacts to tracking error only, not to the transport lag 2·v·d."""
    hist = History(ring_put(hist.x1, n, local.x1), ring_put(hist.x2, n, local.x2))
    x1_ref, x2_ref = history_lookup(hist, n, remote.a1 + 1.0, local.x1, local.x2)
    return hist, x1_ref, x2_ref, p.matched_master_cutoff_factor


def master_matched_force(p: Any, f: Any, rtt: Any, local: Any) -> Any:
    """Contact damping: in contact the slave's force would change by −K̂ per degree the master
    moves, and the master only hears of it one round trip later; the low-frequency part of that
    prediction, −K̂ · RTT · v_m, is a local damper (no delay in its loop), capped for the
    discrete-time loop. Zero at zero delay (the measured round trip is then not used)."""
    _, clip, select = ops(local.x2)
    contact = clip(-f / p.matched_contact_force, 0.0, 1.0)
    damp = clip(p.matched_env_stiffness * (rtt * p.dt), 0.0, p.matched_damping_max)
    return select(rtt > 1.5, f - contact * damp * local.x2, f)


def wave_slave_port(b: Any, u_in: Any, tau: Any) -> tuple[Any, Any]:
    """Slave end: (velocity command, outgoing wave) from the incoming wave and the slave's force.

    ẋ_d = (√(2b) u − τ)/b,  v = (b ẋ_d − τ)/√(2b); power out of the channel ẋ_d τ = (u² − v²)/2.
    """
    r = (2.0 * b) ** 0.5
    xd = (r * u_in - tau) / b
    return xd, (b * xd - tau) / r


def slave_wave_end(p: Any, s: WaveState, local: Any, remote: Any, gain: Any, dt: float
             ) -> tuple[WaveState, Any, tuple]:
    """The desired position comes from the wave integral, so lost packets cause no drift."""
    b = p.wave_impedance
    r = (2.0 * b) ** 0.5
    law = p.law
    # x_sd = (√(2b) U − P)/b with P = ∫τ including this sample's τ, which depends on x_sd through
    # the PD: solved together (implicit), so the port's integrals are exactly the port equations'
    # and the slave end of the channel is passive in discrete time too
    a = (r * remote.a1 - s.mom) / b
    tau = ((law.kp * (a - local.x1) + law.kd * ((a - s.xsd) / dt - local.x2))
           / (1.0 + (law.kp * dt + law.kd) / b))
    xsd = a - tau * dt / b
    xsd_dot = (xsd - s.xsd) / dt
    _, w = wave_slave_port(b, remote.a0, tau)
    w_int = r * xsd - remote.a1
    u = gain * tau / law.force_coeff
    e = (xsd_dot * tau) * dt                          # energy out of the channel this sample
    return WaveState(w, w_int, xsd, s.mom + tau * dt, s.v_int), u, (0.0 * e, e, 0.0 * e)


def slave_matched_reference(p: Any, hist: History, n: Any, local: Any, remote: Any) -> tuple:
    """The slave's PD is (16)'s: the received master state against its own state now."""
    return hist, local.x1, local.x2, p.matched_slave_cutoff_factor


def slave_matched_force(p: Any, f: Any, rtt: Any, local: Any) -> Any:
    return f


class Role(NamedTuple):
    name: str
    half: Any              # (law, x1, x2, x1_remote, x2_remote, uf_remote, gain) -> u
    safe: Any              # (side params, x1, x2, held position) -> u
    wave_end: Any          # (coupling params, wave state, local, remote, gain, dt) -> (state, u, diag)
    matched_reference: Any  # (coupling params, history, n, local, remote) -> (history, x1, x2, cutoff)
    matched_force: Any     # (coupling params, force, round trip in samples, local) -> force


MASTER = Role("master", master_command, master_safe, master_wave_end, master_matched_reference,
              master_matched_force)
SLAVE = Role("slave", slave_command, slave_safe, slave_wave_end, slave_matched_reference,
             slave_matched_force)
ROLES = {r.name: r for r in (MASTER, SLAVE)}
