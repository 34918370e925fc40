"""The compiled estimators (common/core/src/estimators.rs) against the spec's equations.

The references below are transcriptions of docs/spec/ASMADO.md, one equation a line, on one
joint's floats: independent of the crate's code, so they order some sums their own way. An
operation order moves a result by an ulp of the largest term in it; the bound is 1e-12 of the
largest magnitude among a step's inputs and outputs, far below what a wrong sign, gain or
term moves (0.1 % at least). The arrays path (N joints, parameters per joint) must give what
each joint gives alone on floats, within 4 ulps (the same per-joint code).
"""

import math

import numpy as np
import pytest

from common.config import ESTIMATOR_KINDS, load_config
from common.control import estimators as est
from common.control.estimators import estimator_params, make_estimator

pytestmark = pytest.mark.pure

DT = 0.001
BASE = estimator_params(load_config())


def variant(**kw):
    return est.EstimatorParams(**{**{f: getattr(BASE, f) for f in est._FIELDS}, **kw})


VARIANTS = {
    "paper": BASE,
    "layers": variant(boundary_layer=0.05, sigma_dead_zone=0.02, chi_boundary_layer=2.0,
                      coulomb=0.03, coulomb_band=1.5),
    "alpha": variant(alpha1=1.3, alpha2=0.3),
}


# -- the spec's equations, one joint ------------------------------------------------------------

def sgn(x):
    return math.copysign(1.0, x) if x != 0.0 else 0.0


def sat(x):
    return max(-1.0, min(1.0, x))


def sig(x, a):                                    # sig^a(x) = |x|^a sign(x)
    return abs(x) ** a * sgn(x)


def switch(x, layer):                             # sign, or sat(x/δ) in a boundary layer
    return sat(x / layer) if layer > 0.0 else sgn(x)


def dz(x, d):                                     # dz(σ, δ_σ) = σ − δ_σ sat(σ/δ_σ)
    return x - d * sat(x / d) if d > 0.0 else x


def external(p, lumped, x2):                      # the modelled friction added back
    return lumped + p.coulomb * sat(x2 / p.coulomb_band) if p.coulomb else lumped


def ref_dob(p, s, x1, x2, u):
    t_hat = s[0] + p.dob_gain * p.mass * x2                                      # T̂
    out = dict(u_f=external(p, t_hat, x2), t_hat=t_hat)
    zeta = s[0] + DT * -p.dob_gain * (p.force_coeff * u - p.damping * x2 + t_hat)
    return out, (zeta,)


def assist(p, phi, x1, x2, x1n, x2n):
    ed = x2 - x2n                                                                # (10)
    sigma = dz(p.slope * (x1 - x1n) + ed, p.sigma_dead_zone)                     # (11)
    u_c = phi * switch(sigma, p.boundary_layer) + p.reach_gain * sigma \
        + (p.mass * p.slope - p.damping) * ed                                    # (13)
    return sigma, u_c


def nominal(p, x1n, x2n, ku, t_hat, u_c):                                        # (9)
    return x1n + DT * x2n, x2n + DT * (ku + t_hat + u_c - p.damping * x2n) / p.mass


def ref_smado(p, s, x1, x2, u):
    zeta, x1n, x2n = s
    t_hat = zeta + p.dob_gain * p.mass * x2
    sigma, u_c = assist(p, p.smado_gain, x1, x2, x1n, x2n)
    out = dict(u_f=external(p, u_c + t_hat, x2), t_hat=t_hat, u_c=u_c, sigma=sigma,
               phi_hat=p.smado_gain)
    ku = p.force_coeff * u
    return out, (zeta - DT * p.dob_gain * (ku - p.damping * x2 + t_hat),
                 *nominal(p, x1n, x2n, ku, t_hat, u_c))


def ref_asmado(p, s, x1, x2, u):
    phi, zeta, psi, x1n, x2n, phi_hat = s
    chi = x2 - phi                                                               # χ
    t_hat = zeta + p.dob_gain * p.mass * x2                                      # T̂
    r2 = abs(t_hat) + p.gamma                                                    # (7)
    s_chi = switch(chi, p.chi_boundary_layer)
    tau = r2 * s_chi                                                             # τ
    sigma, u_c = assist(p, phi_hat, x1, x2, x1n, x2n)
    out = dict(u_f=external(p, u_c + t_hat, x2), t_hat=t_hat, u_c=u_c, sigma=sigma,   # (15)
               phi_hat=phi_hat, psi_hat=psi, chi=chi, tau=tau, r2=r2)
    ku = p.force_coeff * u
    s_tau = s_chi if p.chi_boundary_layer > 0.0 else sgn(tau)    # sign(τ) = sign(χ) in the layer
    d_phi = (ku + t_hat - p.damping * x2 + p.r1 * sig(chi, p.alpha1) + r2 * s_chi) / p.mass   # (6)
    d_zeta = -p.dob_gain * (ku - p.damping * x2 + t_hat) + (psi + p.r3) * s_tau \
        + p.r4 * abs(tau) ** p.alpha2 * s_tau                                    # (8)
    d_psi = -p.psi_leak * psi + abs(tau)                                         # (8)
    a = abs(sigma)
    d_phi_hat = p.adapt_gain1 * a * sgn(a - p.adapt_threshold) if phi_hat > p.adapt_floor \
        else p.adapt_gain2 * a                                                   # (14)
    new_phi_hat = min(p.phi_max, max(p.adapt_floor, phi_hat + DT * d_phi_hat))   # the clamp
    return out, (phi + DT * d_phi, zeta + DT * d_zeta, psi + DT * d_psi,
                 *nominal(p, x1n, x2n, ku, t_hat, u_c), new_phi_hat)


def ref_asmo(p, s, x1, x2, u):
    v_hat, gain, force = s
    err = x2 - v_hat
    inj = gain * sgn(err) + p.asmo_c * err          # the equivalent output injection
    out = dict(u_f=external(p, force, x2), t_hat=force, phi_hat=gain, chi=err, tau=inj)
    return out, (v_hat + DT * (p.force_coeff * u - p.damping * v_hat + inj) / p.mass,
                 gain + DT * (p.asmo_gamma * abs(err) - p.asmo_leak * gain),
                 force + DT * p.dob_gain * (inj - force))   # low-pass of bandwidth ς


REFERENCE = {"dob": ref_dob, "asmo": ref_asmo, "smado": ref_smado, "asmado": ref_asmado}
STATE_LEN = {"dob": 1, "asmo": 3, "smado": 3, "asmado": 6}


def random_state(kind, rng):
    v = [float(rng.uniform(-2.0, 2.0)) for _ in range(STATE_LEN[kind])]
    if kind == "asmado":
        v[5] = float(rng.uniform(0.0005, 0.6))      # φ̂ both sides of its floor and its clamp
        v[2] = float(rng.uniform(0.0, 1.0))         # ψ̂ ≥ 0
    if kind == "asmo":
        v[1] = float(rng.uniform(0.0, 1.0))         # L̂ ≥ 0
    return tuple(v)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("kind", ESTIMATOR_KINDS)
def test_one_step_is_the_spec_on_floats(kind, variant):
    rng = np.random.default_rng([len(variant), ESTIMATOR_KINDS.index(kind)])
    spec, p = make_estimator(kind), VARIANTS[variant]
    for _ in range(300):
        s = random_state(kind, rng)
        x1, x2, u = (float(rng.uniform(-3.0, 3.0)) for _ in range(3))
        want_out, want_state = REFERENCE[kind](p, s, x1, x2, u)
        o = spec.output(p, s, x1, x2)
        new = spec.update(p, s, o, x1, x2, u, DT)
        got_out = {k: getattr(o, k) for k in want_out}
        unused = [v for k, v in o._asdict().items() if k not in want_out]
        scale = max(1.0, *map(abs, (*s, x1, x2, u, *want_out.values(), *want_state)))
        for k, v in want_out.items():
            assert abs(got_out[k] - v) <= 1e-12 * scale, (k, got_out[k], v)
        assert all(v == 0.0 for v in unused)
        assert len(new) == len(want_state)
        for k, (a, b) in enumerate(zip(new, want_state)):
            assert abs(a - b) <= 1e-12 * scale, (k, a, b)


def test_the_estimators_start_with_no_force_and_the_spec_initial_state():
    s = est.asmado_init(BASE, 0.3, -1.0)
    assert s == (-1.0, BASE.dob_gain * BASE.mass, 0.0, 0.3, -1.0, 2.0 * BASE.adapt_floor)
    for kind in ESTIMATOR_KINDS:
        spec = make_estimator(kind)
        assert spec.output(BASE, spec.init(BASE, 0.3, -1.0), 0.3, -1.0).u_f == 0.0


def ulps_apart(a, b) -> float:
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    scale = np.spacing(max(np.max(np.abs(a)), np.max(np.abs(b)), 1e-300))
    return float(np.max(np.abs(a - b)) / scale)


@pytest.mark.parametrize("kind", ESTIMATOR_KINDS)
def test_n_joints_over_arrays_are_each_joint_on_floats(kind):
    rng = np.random.default_rng(ESTIMATOR_KINDS.index(kind))
    n = 5
    kw = {f: getattr(VARIANTS["layers"], f) for f in est._FIELDS}
    kw.update(mass=BASE.mass * rng.uniform(0.8, 1.2, n), gamma=BASE.gamma * rng.uniform(0.8, 1.2, n))
    pa = est.EstimatorParams(**kw)
    joint = [est.EstimatorParams(**{k: (v[j] if isinstance(v, np.ndarray) else v)
                                    for k, v in kw.items()}) for j in range(n)]
    spec = make_estimator(kind)
    x1, x2 = rng.uniform(-3, 3, n), rng.uniform(-3, 3, n)
    s = spec.init(pa, x1, x2)
    assert all(np.shape(v) == (n,) for v in s)
    for _ in range(50):
        x1, x2, u = (rng.uniform(-3, 3, n) for _ in range(3))
        o = spec.output(pa, s, x1, x2)
        new = spec.update(pa, s, o, x1, x2, u, DT)
        for j in range(n):
            sj = tuple(float(v[j]) for v in s)
            oj = spec.output(joint[j], sj, float(x1[j]), float(x2[j]))
            assert ulps_apart([v[j] for v in o], oj) <= 4.0
            nj = spec.update(joint[j], sj, oj, float(x1[j]), float(x2[j]), float(u[j]), DT)
            assert ulps_apart([v[j] for v in new], nj) <= 4.0
        s = new
