"""Force estimators: DOB, ASMO, SMADO and ASMADO, as pure steps computed by the compiled core.

Each estimator is three pure functions over an immutable state (see `docs/spec/ASMADO.md`):

- ``init(p, x1, x2) -> state``
- ``output(p, state, x1, x2) -> EstimatorOutput``: everything that depends on the state at sample
  n alone (step 2 of the spec's step order), including the force value ``u_f`` a side uses and
  sends;
- ``update(p, state, out, x1, x2, u, dt) -> state``: forward Euler to n+1 with the *applied*
  (saturated) command ``u[n]`` (step 5).

The equations are the crate's (`common/core/src/estimators.rs`, the only copy); this module
holds their parameters and states as Python types and converts at the call. The same names
take Python floats (one joint, the real-time path) and numpy arrays (several joints or a batch
of simulated runs); parameters may be floats or arrays of the batch's shape. A state's fields
are floats, or rows of one array.

DOB, SMADO and ASMO are the spec's reconstructions (the paper gives no equations for them).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Callable, NamedTuple

from common import _core
from common.config import ESTIMATOR_KINDS, Config
from common.errors import ConfigError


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



# -- states -------------------------------------------------------------------------------------

class DobState(NamedTuple):
    zeta: Any


class SmadoState(NamedTuple):
    """DOB + sliding-mode assist with a fixed switching gain."""
    zeta: Any
    x1n: Any
    x2n: Any


class AsmadoState(NamedTuple):
    """ASMADO (6)-(15)."""
    phi: Any     # ϕ, auxiliary variable of (6)
    zeta: Any    # ζ of (8)
    psi: Any     # ψ̂ of (8)
    x1n: Any     # virtual nominal subsystem (9)
    x2n: Any
    phi_hat: Any  # φ̂ of (14)


class AsmoState(NamedTuple):
    """ASMO: adaptive sliding-mode velocity observer."""
    v_hat: Any   # observed velocity
    gain: Any    # adaptive switching gain L̂
    force: Any   # low-passed equivalent output injection


# -- the compiled core's calls ------------------------------------------------------------------

_FIELDS = tuple(f.name for f in fields(EstimatorParams))
assert _FIELDS == tuple(_core.ESTIMATOR_PARAM_NAMES)
assert tuple(_core.KINDS) == ESTIMATOR_KINDS

_COMPILED: dict[int, tuple[EstimatorParams, Any]] = {}
_tuple_new = tuple.__new__


def compiled(p: EstimatorParams) -> Any:
    """The crate's copy of `p`, built once per parameter set (they are frozen)."""
    hit = _COMPILED.get(id(p))
    if hit is not None and hit[0] is p:
        return hit[1]
    c = _core.EstimatorParams(tuple(getattr(p, f) for f in _FIELDS))
    if len(_COMPILED) > 256:
        _COMPILED.clear()
    _COMPILED[id(p)] = (p, c)
    return c


def _functions(k: int, state: type) -> tuple[Callable, Callable, Callable]:
    """init, output and update of the crate's estimator `k`, on floats or on arrays."""

    def init(p: EstimatorParams, x1: Any, x2: Any) -> Any:
        if isinstance(x1, float) and isinstance(x2, float):
            return _tuple_new(state, compiled(p).init_f(k, x1, x2))
        return _tuple_new(state, compiled(p).init_a(k, x1, x2))

    def output(p: EstimatorParams, s: Any, x1: Any, x2: Any) -> EstimatorOutput:
        if isinstance(x1, float) and isinstance(x2, float):
            return _tuple_new(EstimatorOutput, compiled(p).output_f(k, s, x1, x2))
        return _tuple_new(EstimatorOutput, compiled(p).output_a(k, s, x1, x2))

    def update(p: EstimatorParams, s: Any, o: EstimatorOutput, x1: Any, x2: Any, u: Any,
               dt: float) -> Any:
        if isinstance(x1, float) and isinstance(x2, float) and isinstance(u, float):
            return _tuple_new(state, compiled(p).update_f(k, s, o, x1, x2, u, dt))
        return _tuple_new(state, compiled(p).update_a(k, s, o, x1, x2, u, dt))

    return init, output, update


# -- the table ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class EstimatorSpec:
    """One estimator: its name and its three pure functions."""
    name: str
    init: Callable[..., Any]
    output: Callable[..., EstimatorOutput]
    update: Callable[..., Any]


_STATES = {"dob": DobState, "asmo": AsmoState, "smado": SmadoState, "asmado": AsmadoState}
ESTIMATORS: dict[str, EstimatorSpec] = {
    name: EstimatorSpec(name, *_functions(k, _STATES[name])) for k, name in enumerate(ESTIMATOR_KINDS)}

dob_init, dob_output, dob_update = ESTIMATORS["dob"].init, ESTIMATORS["dob"].output, ESTIMATORS["dob"].update
asmo_init, asmo_output, asmo_update = (ESTIMATORS["asmo"].init, ESTIMATORS["asmo"].output,
                                       ESTIMATORS["asmo"].update)
smado_init, smado_output, smado_update = (ESTIMATORS["smado"].init, ESTIMATORS["smado"].output,
                                          ESTIMATORS["smado"].update)
asmado_init, asmado_output, asmado_update = (ESTIMATORS["asmado"].init, ESTIMATORS["asmado"].output,
                                             ESTIMATORS["asmado"].update)


def make_estimator(kind: str) -> EstimatorSpec:
    """The estimator called `kind`; an unknown name lists the valid ones."""
    try:
        return ESTIMATORS[kind]
    except KeyError:
        raise ConfigError(f"estimator {kind!r} is not one of {', '.join(ESTIMATORS)}") from None
