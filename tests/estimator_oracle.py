"""The Python estimators the compiled core (common/core/src/estimators.rs) replaced: the oracle
tests/test_core_estimators.py compares the crate with, step by step and over whole runs, on
floats and on numpy arrays. Not part of the product; its parameters and outputs are the
product's own types."""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import numpy as np



# -- operations that differ between floats and arrays -------------------------------------------

def _sign_f(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _clip_f(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


def _select_f(cond: bool, a: float, b: float) -> float:
    return a if cond else b


_FLOAT_OPS = (_sign_f, _clip_f, _select_f)
def _clip_a(x: Any, lo: Any, hi: Any) -> Any:
    return np.minimum(np.maximum(x, lo), hi)     # np.clip's wrapper costs more than both


_ARRAY_OPS = (np.sign, _clip_a, np.where)


def _ops(x: Any) -> tuple[Callable, Callable, Callable]:
    return _FLOAT_OPS if type(x) is float else _ARRAY_OPS


def _external(p: "EstimatorParams", lumped: Any, x2: Any) -> Any:
    """The external force from the lumped disturbance estimate, as a reaction-force observer
    forms it: the estimate is T_f − F_c sign(ẋ), so the modelled friction is added back (ramped
    over ±coulomb_band so that velocity noise at rest does not flip it)."""
    c = p.coulomb
    if type(c) is float and c == 0.0:
        return lumped
    clip = _ops(x2)[1]
    return lumped + c * clip(x2 / p.coulomb_band, -1.0, 1.0)


def _dead_zone(x: Any, d: Any) -> Any:
    """x − d·sat(x/d): zero on |x| ≤ d, x ∓ d outside (d = 0 leaves x as is)."""
    if type(d) is float:
        return x if d == 0.0 else x - d * _ops(x)[1](x / d, -1.0, 1.0)
    return x - d * _clip_a(x / np.maximum(d, 1e-300), -1.0, 1.0)


def _sign_or_sat(x: Any, d: Any) -> Any:
    """sign(x), or sat(x/d) with a boundary layer d > 0 (a run with d = 0 keeps the sign)."""
    sign, clip, select = _ops(x)
    if type(d) is float:
        return sign(x) if d == 0.0 else clip(x / d, -1.0, 1.0)
    return select(d > 0.0, clip(x / np.maximum(d, 1e-300), -1.0, 1.0), sign(x))


def _chi_switch(p: "EstimatorParams", chi: Any) -> Any:
    """sign(χ) of (6)–(8), or sat(χ/δ_χ) with a boundary layer δ_χ > 0."""
    return _sign_or_sat(chi, p.chi_boundary_layer)


def _switch(p: "EstimatorParams", sigma: Any) -> Any:
    """sign(σ) of (13)–(14), or sat(σ/δ) with a boundary layer δ > 0."""
    return _sign_or_sat(sigma, p.boundary_layer)


from common.control.estimators import EstimatorOutput, EstimatorParams  # noqa: E402


# -- DOB ----------------------------------------------------------------------------------------

class DobState(NamedTuple):
    zeta: Any


def dob_init(p: EstimatorParams, x1: Any, x2: Any) -> DobState:
    return DobState(zeta=-p.dob_gain * p.mass * x2)


def dob_output(p: EstimatorParams, s: DobState, x1: Any, x2: Any) -> EstimatorOutput:
    t_hat = s.zeta + p.dob_gain * p.mass * x2
    z = 0.0 * t_hat
    return EstimatorOutput(_external(p, t_hat, x2), t_hat, z, z, z, z, z, z, z)


def dob_update(p: EstimatorParams, s: DobState, o: EstimatorOutput, x1: Any, x2: Any, u: Any,
               dt: float) -> DobState:
    return DobState(s.zeta - dt * p.dob_gain * (p.force_coeff * u - p.damping * x2 + o.t_hat))


# -- SMADO: DOB + sliding-mode assist with a fixed switching gain --------------------------------

class SmadoState(NamedTuple):
    zeta: Any
    x1n: Any
    x2n: Any


def smado_init(p: EstimatorParams, x1: Any, x2: Any) -> SmadoState:
    return SmadoState(zeta=-p.dob_gain * p.mass * x2, x1n=x1 + 0.0, x2n=x2 + 0.0)


def smado_output(p: EstimatorParams, s: SmadoState, x1: Any, x2: Any) -> EstimatorOutput:
    t_hat = s.zeta + p.dob_gain * p.mass * x2
    ed = x2 - s.x2n
    sigma = _dead_zone(p.slope * (x1 - s.x1n) + ed, p.sigma_dead_zone)
    phi = p.smado_gain + 0.0 * sigma
    u_c = phi * _switch(p, sigma) + p.reach_gain * sigma + (p.mass * p.slope - p.damping) * ed
    z = 0.0 * t_hat
    return EstimatorOutput(_external(p, u_c + t_hat, x2), t_hat, u_c, sigma, phi, z, z, z, z)


def smado_update(p: EstimatorParams, s: SmadoState, o: EstimatorOutput, x1: Any, x2: Any, u: Any,
                 dt: float) -> SmadoState:
    ku = p.force_coeff * u
    return SmadoState(
        zeta=s.zeta - dt * p.dob_gain * (ku - p.damping * x2 + o.t_hat),
        x1n=s.x1n + dt * s.x2n,
        x2n=s.x2n + dt * (ku + o.t_hat + o.u_c - p.damping * s.x2n) / p.mass,
    )


# -- ASMADO (6)-(15) ----------------------------------------------------------------------------

class AsmadoState(NamedTuple):
    phi: Any     # ϕ, auxiliary variable of (6)
    zeta: Any    # ζ of (8)
    psi: Any     # ψ̂ of (8)
    x1n: Any     # virtual nominal subsystem (9)
    x2n: Any
    phi_hat: Any  # φ̂ of (14)


def asmado_init(p: EstimatorParams, x1: Any, x2: Any) -> AsmadoState:
    z = 0.0 * x1
    return AsmadoState(phi=x2 + 0.0, zeta=-p.dob_gain * p.mass * x2, psi=z,
                       x1n=x1 + 0.0, x2n=x2 + 0.0, phi_hat=2.0 * p.adapt_floor + z)


def asmado_output(p: EstimatorParams, s: AsmadoState, x1: Any, x2: Any) -> EstimatorOutput:
    chi = x2 - s.phi
    t_hat = s.zeta + p.dob_gain * p.mass * x2
    r2 = abs(t_hat) + p.gamma
    tau = r2 * _chi_switch(p, chi)
    ed = x2 - s.x2n
    sigma = _dead_zone(p.slope * (x1 - s.x1n) + ed, p.sigma_dead_zone)
    u_c = s.phi_hat * _switch(p, sigma) + p.reach_gain * sigma + (p.mass * p.slope - p.damping) * ed
    return EstimatorOutput(_external(p, u_c + t_hat, x2), t_hat, u_c, sigma, s.phi_hat, s.psi,
                           chi, tau, r2)


def asmado_update(p: EstimatorParams, s: AsmadoState, o: EstimatorOutput, x1: Any, x2: Any, u: Any,
                  dt: float) -> AsmadoState:
    sign, clip, select = _ops(x1)
    ku = p.force_coeff * u
    chi, tau, t_hat = o.chi, o.tau, o.t_hat
    sgn_chi = _chi_switch(p, chi)
    abs_tau = abs(tau)
    a1 = p.alpha1
    sig_chi = chi if (type(a1) is float and a1 == 1.0) else abs(chi) ** a1 * sign(chi)  # sig^1 = id
    d = p.chi_boundary_layer
    # in the layer τ = r̂2 sat(χ/δ_χ), and sign(τ) is smoothed the same way
    sgn_tau = sign(tau) if (type(d) is float and d == 0.0) else sgn_chi
    sig_tau = abs_tau ** p.alpha2 * sgn_tau
    phi = s.phi + dt * (ku + t_hat - p.damping * x2 + p.r1 * sig_chi + o.r2 * sgn_chi) / p.mass
    zeta = s.zeta + dt * (-p.dob_gain * (ku - p.damping * x2 + t_hat)
                          + (s.psi + p.r3) * sgn_tau + p.r4 * sig_tau)
    psi = s.psi + dt * (abs_tau - p.psi_leak * s.psi)
    abs_sigma = abs(o.sigma)
    rate = select(s.phi_hat > p.adapt_floor,
                  p.adapt_gain1 * abs_sigma * sign(abs_sigma - p.adapt_threshold),
                  p.adapt_gain2 * abs_sigma)
    phi_hat = clip(s.phi_hat + dt * rate, p.adapt_floor, p.phi_max)
    return AsmadoState(
        phi=phi, zeta=zeta, psi=psi,
        x1n=s.x1n + dt * s.x2n,
        x2n=s.x2n + dt * (ku + t_hat + o.u_c - p.damping * s.x2n) / p.mass,
        phi_hat=phi_hat,
    )


# -- ASMO: adaptive sliding-mode velocity observer ----------------------------------------------

class AsmoState(NamedTuple):
    v_hat: Any   # observed velocity
    gain: Any    # adaptive switching gain L̂
    force: Any   # low-passed equivalent output injection


def asmo_init(p: EstimatorParams, x1: Any, x2: Any) -> AsmoState:
    z = 0.0 * x2
    return AsmoState(v_hat=x2 + 0.0, gain=z, force=z)


def asmo_output(p: EstimatorParams, s: AsmoState, x1: Any, x2: Any) -> EstimatorOutput:
    sign = _ops(x1)[0]
    err = x2 - s.v_hat
    inj = s.gain * sign(err) + p.asmo_c * err
    z = 0.0 * err
    return EstimatorOutput(_external(p, s.force, x2), s.force, z, z, s.gain, z, err, inj, z)


def asmo_update(p: EstimatorParams, s: AsmoState, o: EstimatorOutput, x1: Any, x2: Any, u: Any,
                dt: float) -> AsmoState:
    inj = o.tau
    return AsmoState(
        v_hat=s.v_hat + dt * (p.force_coeff * u - p.damping * s.v_hat + inj) / p.mass,
        gain=s.gain + dt * (p.asmo_gamma * abs(o.chi) - p.asmo_leak * s.gain),
        force=s.force + dt * p.dob_gain * (inj - s.force),
    )


ORACLE = {"dob": (dob_init, dob_output, dob_update), "asmo": (asmo_init, asmo_output, asmo_update),
          "smado": (smado_init, smado_output, smado_update),
          "asmado": (asmado_init, asmado_output, asmado_update)}
