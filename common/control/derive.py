"""Gains from the motor: a motor's nominal model and gains from its identified parameters, keeping
the closed-loop bandwidths of the paper's Table II design (docs/real-motors.md, "Gains from the
motor", has the algebra).

The identified joint, in the controller's units (deg, force units), is M = J / (k_t · k_θ),
B = b / (k_t · k_θ), F_c = F_c,SI / k_t. Its inertia ratio to Table II's nominal model is
s = M / M_ref. Every term of the side's dynamics that is divided by M (the plant, the law's
error mode, the estimators' nominal subsystems) keeps its poles when each gain whose unit holds
a force is multiplied by s; gains in 1/s (the slope λ, the leak ε) and thresholds on velocity
are rates and stay. Three exceptions: k_d makes up for the motor's own damping so that the error
mode's (B + 2 k_d) / M is Table II's; r4 multiplies |τ|^α2, so it scales by s^(1 − α2); and the
DOB bandwidth ς keeps its ratio to the contact frequency √(K_e / M), because the wall's
stiffness K_e is the world's and does not scale with the motor: ς ∝ 1/√s. Environment and
operator keys (env.*, operator.*, matched's K̂ and contact force) and the command's limit
(the actuator's torque limit) do not scale either.

Pure: (config) -> {key: (value, source)}; `common.config.load_layers` applies it to the keys no
file or --set chose.
"""

from __future__ import annotations

from typing import Any

from common.config import Config
from common.errors import ConfigError

# keys whose unit holds one force: they scale with the inertia ratio
FORCE_KEYS = ("bilateral.kp", "estimator.r1", "estimator.gamma", "estimator.r3",
              "estimator.reach_gain", "estimator.adapt_gain1", "estimator.adapt_gain2",
              "estimator.adapt_floor", "estimator.phi_max", "estimator.smado_gain",
              "estimator.asmo_c", "estimator.asmo_gamma", "bilateral.wave_impedance",
              "bilateral.matched_damping_max", "runtime.safe_damping", "runtime.hold_stiffness")


DOB_DT_MAX = 0.5                 # the largest ς · dt a derived DOB bandwidth may have


def _get(cfg: Any, key: str) -> Any:
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def identified_model(cfg: Config) -> tuple[float, float, float]:
    """(M, B, F_c) of the identified joint in the controller's units."""
    i, c = cfg.identified, cfg.can
    if not i.inertia_kg_m2 > 0:
        raise ConfigError("config key 'gains.derive': 'identified' needs identified.inertia_kg_m2 "
                          f"> 0, got {i.inertia_kg_m2} (run teleop can identify --write FILE and "
                          "add --config FILE)")
    k = c.torque_nm_per_unit * c.position_deg_per_rad
    return i.inertia_kg_m2 / k, i.damping_nm_s_rad / k, i.coulomb_nm / c.torque_nm_per_unit


def inertia_ratio(cfg: Config, ref: Config | None = None) -> float:
    """s = M / M_ref: the identified joint's inertia over Table II's nominal one."""
    ref = ref or Config()
    return identified_model(cfg)[0] / ref.nominal.mass


def derived_keys(cfg: Config, ref: Config | None = None) -> dict[str, tuple[Any, str]]:
    """Every key the identified model sets: nominal.* ("identified") and the gains ("derived"),
    scaled from `ref` (Table II's defaults)."""
    ref = ref or Config()
    m, b, fc = identified_model(cfg)
    s = m / ref.nominal.mass
    out: dict[str, tuple[Any, str]] = {
        "nominal.mass": (m, "identified"),
        "nominal.damping": (b, "identified"),
        "nominal.coulomb": (fc, "identified"),
    }
    for key in FORCE_KEYS:
        out[key] = (s * _get(ref, key), "derived")
    e = ref.estimator
    out["estimator.r4"] = (e.r4 * s ** (1.0 - e.alpha2), "derived")
    # the error mode M ë + (B + 2 k_d) ė + 2 k_p e: k_p · s keeps ω = √(2 k_p / M); k_d keeps
    # (B + 2 k_d) / M, taking up the difference between the motor's damping and s · B_ref
    kd = s * ref.bilateral.kd + 0.5 * (s * ref.nominal.damping - b)
    out["bilateral.kd"] = (max(kd, 0.0), "derived")
    # the estimators resolve a contact whose frequency √(K_e / M) is set by the world's
    # stiffness, which does not scale: ς keeps its ratio to it, ς ∝ 1/√s, within what forward
    # Euler at the loop's period resolves (pole 1 − ς dt)
    dob = ref.estimator.dob_gain / s ** 0.5
    out["estimator.dob_gain"] = (min(dob, DOB_DT_MAX / cfg.runtime.period_s), "derived")
    # the command's limit is the actuator's, not a bandwidth: the operator's and the wall's
    # forces do not scale with the joint's inertia, so a lighter joint needs the same reach
    if cfg.actuator.kind != "sim":
        out["bilateral.u_max"] = (cfg.can.max_torque_nm / cfg.can.torque_nm_per_unit, "derived")
    return out
