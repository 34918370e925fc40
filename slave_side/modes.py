"""The slave's end of the delay modes that are not symmetric (wave, matched)."""

from __future__ import annotations

from typing import Any

from common.control.delay_modes import History, WaveState


def wave_slave_port(b: Any, u_in: Any, tau: Any) -> tuple[Any, Any]:
    """Slave end: (velocity command, outgoing wave) from the incoming wave and the slave's force.

    ẋ_d = (√(2b) u − τ)/b,  v = (b ẋ_d − τ)/√(2b); power out of the channel ẋ_d τ = (u² − v²)/2.
    """
    r = (2.0 * b) ** 0.5
    xd = (r * u_in - tau) / b
    return xd, (b * xd - tau) / r


def wave_end(p: Any, s: WaveState, local: Any, remote: Any, gain: Any, dt: float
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


def matched_reference(p: Any, hist: History, n: Any, local: Any, remote: Any) -> tuple:
    """The slave's PD is (16)'s: the received master state against its own state now."""
    return hist, local.x1, local.x2, p.matched_slave_cutoff_factor


def matched_force(p: Any, f: Any, rtt: Any, local: Any) -> Any:
    return f
