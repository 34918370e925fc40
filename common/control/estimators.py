"""Force estimators: DOB, ASMO, SMADO and ASMADO, as pure steps.

Each estimator is three pure functions over an immutable state (see `../shared/spec/ASMADO.md`):

- ``init(p, x1, x2) -> state``
- ``output(p, state, x1, x2) -> EstimatorOutput``: everything that depends on the state at sample
  n alone (step 2 of the spec's step order), including the force value ``u_f`` a side uses and
  sends;
- ``update(p, state, out, x1, x2, u, dt) -> state``: forward Euler to n+1 with the *applied*
  (saturated) command ``u[n]`` (step 5).

The same code runs on Python floats (one joint, the real-time path) and on numpy arrays (several
joints or a batch of simulated runs): the few non-arithmetic operations (sign, clip, select) are
taken from a table chosen by the type of the measurement. Parameters may be floats or arrays of
the batch's shape.

DOB, SMADO and ASMO are the spec's reconstructions (the paper gives no equations for them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Callable, NamedTuple

import numpy as np

from common.config import ESTIMATOR_KINDS, Config
from common.errors import ConfigError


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


# -- parameters ---------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class EstimatorParams:
    """Nominal model and gains of every estimator; floats, or arrays for a batch."""
    mass: Any = 0.0025            # M_n
    damping: Any = 0.04           # B_n
    force_coeff: Any = 1.0        # k
    dob_gain: Any = 100.0         # ς
    r1: Any = 1.0
    alpha1: Any = 1.0
    gamma: Any = 3.8              # Γ
    r3: Any = 1.0
    r4: Any = 2.0
    alpha2: Any = 0.1
    psi_leak: Any = 100.0         # ε
    slope: Any = 1.0              # λ
    reach_gain: Any = 1.0         # κ
    adapt_gain1: Any = 0.5        # ϖ1
    adapt_gain2: Any = 0.5        # ϖ2
    adapt_threshold: Any = 0.13   # υ
    adapt_floor: Any = 0.001      # ϱ
    phi_max: Any = 0.5
    smado_gain: Any = 0.014       # φ_SMADO
    boundary_layer: Any = 0.0     # δ: sign(σ) → sat(σ/δ) in the assist (0: the paper's sign)
    sigma_dead_zone: Any = 0.0    # δ_σ: the assist and (14) see dz(σ, δ_σ) (0: σ itself)
    chi_boundary_layer: Any = 0.0  # δ_χ: sign(χ) → sat(χ/δ_χ) in (6)–(8) (0: the paper's sign)
    coulomb: Any = 0.0            # modelled Coulomb friction F̂_c, added back to u_f
    coulomb_band: Any = 1.0       # |ẋ| (deg/s) over which F̂_c sign(ẋ) ramps through zero
    asmo_c: Any = 1.0
    asmo_gamma: Any = 20.0
    asmo_leak: Any = 10.0


def estimator_params(cfg: Config) -> EstimatorParams:
    """The estimator parameters of a configuration."""
    e, n = cfg.estimator, cfg.nominal
    kw = {f.name: getattr(e, f.name) for f in fields(EstimatorParams) if hasattr(e, f.name)}
    f = 1.0 + n.model_error
    kw.update(mass=n.mass * f, damping=n.damping * f, force_coeff=n.force_coeff,
              coulomb=n.coulomb, coulomb_band=n.coulomb_band_dps,
              sigma_dead_zone=cfg.measurement.sigma_dead_zone_dps,
              chi_boundary_layer=cfg.measurement.chi_boundary_layer_dps)
    return EstimatorParams(**kw)


def stack_params(params: list[EstimatorParams]) -> EstimatorParams:
    """One parameter set for a batch: a field equal in every run stays a float."""
    kw = {}
    for f in fields(EstimatorParams):
        vals = [getattr(p, f.name) for p in params]
        kw[f.name] = vals[0] if all(v == vals[0] for v in vals) else np.asarray(vals, dtype=float)
    return EstimatorParams(**kw)


# -- the output every estimator gives -----------------------------------------------------------

class EstimatorOutput(NamedTuple):
    """Outputs at sample n. Fields an estimator has no use for are zero.

    ASMO reuses ``chi`` for its velocity-observer error ``x2 − v̂``, ``tau`` for its output
    injection and ``phi_hat`` for its adaptive gain ``L̂``.
    """
    u_f: Any       # the force value the side uses and sends (15)
    t_hat: Any     # the (adaptive) DOB's estimate T̂
    u_c: Any       # the sliding-mode assist (13)
    sigma: Any     # sliding variable (11)
    phi_hat: Any   # adaptive switching gain φ̂
    psi_hat: Any   # ψ̂ of (8)
    chi: Any       # auxiliary error χ
    tau: Any       # τ = r̂2 sign(χ)
    r2: Any        # r̂2 of (7)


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


# -- the table ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class EstimatorSpec:
    """One estimator: its name and its three pure functions."""
    name: str
    init: Callable[..., Any]
    output: Callable[..., EstimatorOutput]
    update: Callable[..., Any]


ESTIMATORS: dict[str, EstimatorSpec] = {
    "dob": EstimatorSpec("dob", dob_init, dob_output, dob_update),
    "asmo": EstimatorSpec("asmo", asmo_init, asmo_output, asmo_update),
    "smado": EstimatorSpec("smado", smado_init, smado_output, smado_update),
    "asmado": EstimatorSpec("asmado", asmado_init, asmado_output, asmado_update),
}
assert tuple(ESTIMATORS) == ESTIMATOR_KINDS


def make_estimator(kind: str) -> EstimatorSpec:
    """The estimator called `kind`; an unknown name lists the valid ones."""
    try:
        return ESTIMATORS[kind]
    except KeyError:
        raise ConfigError(f"estimator {kind!r} is not one of {', '.join(ESTIMATORS)}") from None


def is_finite(state: Any) -> bool:
    """True if every field of a scalar state is finite."""
    return all(math.isfinite(v) for v in state)
