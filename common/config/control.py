"""The sections of the method: the nominal model and the plant (1), the estimators, the
bilateral law (16) and its delay modes, the operator (43) and the wall, the coupled arm, the
identified model and where the gains come from (`common.control`, `sim`). Every gain is a key
here with the default of the paper's Table II (`../shared/spec/ASMADO.md`), in the paper's
units: degrees, deg/s, force units."""

from __future__ import annotations

from dataclasses import dataclass

from common.config.fields import fld

ESTIMATOR_KINDS = ("dob", "asmo", "smado", "asmado")
DELAY_MODES = ("plain", "tdpa", "wave", "predict", "filtered_tdpa", "matched")
ROBUST_MODES = tuple(m for m in DELAY_MODES if m != "plain")


@dataclass(frozen=True)
class NominalConfig:
    """The nominal model the estimators and the law use (Table II)."""
    mass: float = fld(0.0025, "nominal inertia M_n", lo=0.0, lo_open=True)
    damping: float = fld(0.04, "nominal viscous friction B_n", lo=0.0)
    force_coeff: float = fld(1.0, "force coefficient k of (1), k(m) = k(s)", lo=0.0, lo_open=True)
    coulomb: float = fld(0.0, "modelled Coulomb friction F̂_c: the estimators add it back to "
                         "their lumped estimate so that u_f is the external force, as a "
                         "reaction-force observer does", lo=0.0)
    coulomb_band_dps: float = fld(1.0, "|velocity| (deg/s) over which the modelled friction "
                                  "ramps through zero", lo=0.0, lo_open=True)
    model_error: float = fld(0.0, "fraction by which the M_n and B_n the controller uses differ "
                             "from the values above (0.2: both 20 % high; the real joint's "
                             "model is never exact)", lo=-0.9, hi=10.0)


@dataclass(frozen=True)
class PlantConfig:
    """The true simulated plant (1); may differ from the nominal model."""
    mass: float = fld(0.0025, "true inertia M", lo=0.0, lo_open=True)
    damping: float = fld(0.04, "true viscous friction B", lo=0.0)
    force_coeff: float = fld(1.0, "true force coefficient k", lo=0.0, lo_open=True)
    coulomb: float = fld(0.0, "Coulomb friction magnitude (force units)", lo=0.0)
    viscous_extra: float = fld(0.0, "viscous friction of the real joint beyond plant.damping "
                               "(force per deg/s); the nominal model does not know it", lo=0.0)
    force_coeff_error: float = fld(0.0, "torque-constant error: the true k is "
                                   "plant.force_coeff · (1 + this)", lo=-0.9, hi=10.0)
    cogging: float = fld(0.0, "cogging ripple amplitude (force units): −this · sin(2π x / "
                         "cogging_period_deg) acts on the joint", lo=0.0)
    cogging_period_deg: float = fld(4.0, "cogging period at the joint (deg): 360 / (slots · "
                                    "gear ratio) for a geared motor", lo=0.0, lo_open=True)
    load: float = fld(0.0, "a constant load on the joint (force units, + toward +x), e.g. "
                           "gravity on an arm held level; the nominal model does not know it")


@dataclass(frozen=True)
class EstimatorConfig:
    """The force estimators. ASMADO gains are Table II; the others are the spec's readings."""
    kind: str = fld("asmado", "which estimator runs", choices=ESTIMATOR_KINDS)
    dob_gain: float = fld(100.0, "DOB bandwidth ς (rad/s)", lo=0.0, lo_open=True)
    r1: float = fld(1.0, "ASMADO gain r1", lo=0.0)
    alpha1: float = fld(1.0, "ASMADO exponent α1 (≥ 1; ≤ 1.5 is safe with forward Euler)", lo=1.0)
    gamma: float = fld(3.8, "ASMADO gain Γ = Γ1 + Γ2", lo=0.0)
    r3: float = fld(1.0, "ASMADO gain r3", lo=0.0)
    r4: float = fld(2.0, "ASMADO gain r4", lo=0.0)
    alpha2: float = fld(0.1, "ASMADO exponent α2", lo=0.0, hi=1.0)
    psi_leak: float = fld(100.0, "adaptive gain ε (leakage of ψ̂)", lo=0.0)
    slope: float = fld(1.0, "sliding-surface slope λ of (11)", lo=0.0)
    reach_gain: float = fld(1.0, "reaching-law gain κ of (13)", lo=0.0)
    adapt_gain1: float = fld(0.5, "adaptive gain ϖ1 of (14)", lo=0.0)
    adapt_gain2: float = fld(0.5, "adaptive gain ϖ2 of (14)", lo=0.0)
    adapt_threshold: float = fld(0.13, "adaptive threshold υ of (14)", lo=0.0)
    adapt_floor: float = fld(0.001, "adaptive floor ϱ of (14)", lo=0.0)
    phi_max: float = fld(0.5, "clamp on φ̂ (discrete-time guard, not in the paper)", lo=0.0)
    smado_gain: float = fld(0.014, "SMADO fixed switching gain φ_SMADO", lo=0.0)
    boundary_layer: float = fld(0.0, "SMADO/ASMADO: the assist's sign(σ) becomes sat(σ/δ) with "
                                "this δ (deg/s; 0 = the paper's sign)", lo=0.0)
    asmo_c: float = fld(1.0, "ASMO linear injection gain c", lo=0.0)
    asmo_gamma: float = fld(20.0, "ASMO adaptation rate γ", lo=0.0)
    asmo_leak: float = fld(10.0, "ASMO gain leakage ε_L", lo=0.0)


@dataclass(frozen=True)
class BilateralConfig:
    """The four-channel law (16) and its network extensions."""
    kp: float = fld(2.0, "position gain k_p", lo=0.0)
    kd: float = fld(0.05, "velocity gain k_d", lo=0.0)
    u_max: float = fld(20.0, "command saturation |u| ≤ u_max (force units)", lo=0.0, lo_open=True)
    delay_mode: str = fld("auto", "delay handling: plain is the paper's (16); the others are the "
                          "delay-robust modes (docs/delay-modes.md); auto = robust_mode for the "
                          "two processes and for simulated runs with delay, else plain",
                          choices=("auto", *DELAY_MODES))
    robust_mode: str = fld("matched", "the delay-robust mode that auto selects", choices=ROBUST_MODES)
    assumed_delay_ms: float = fld(0.0, "nominal one-way delay (ms), used by predict only until the "
                                  "packet echo has measured the real one", lo=0.0)
    wave_impedance: float = fld(0.5, "wave impedance b of the wave mode (force per deg/s)",
                                lo=0.0, lo_open=True)
    predict_cutoff_factor: float = fld(2.0, "predict: received-force low-pass cut-off "
                                       "ω_c = factor / measured round trip (rad/s per 1/s)",
                                       lo=0.0, lo_open=True)
    predict_velocity_delay_s: float = fld(0.004, "predict: remote velocity weight in the PD is "
                                          "1/(1 + round trip / this)", lo=0.0, lo_open=True)
    delay_smoothing_s: float = fld(0.2, "predict, filtered_tdpa, matched: time constant of the "
                                   "measured delay their gains are scheduled on (0 = each "
                                   "sample's own: follows every tick of jitter)", lo=0.0)
    matched_history_ms: float = fld(500.0, "matched: how far back the master keeps its own "
                                    "states (ms); a longer round trip uses the oldest kept one",
                                    lo=1.0)
    matched_master_cutoff_factor: float = fld(2.0, "matched: low-pass cut-off of the slave force "
                                              "the master receives, ω_c = factor / round trip",
                                              lo=0.0, lo_open=True)
    matched_env_stiffness: float = fld(200.0, "matched: environment stiffness K̂ (per degree) "
                                       "of the master's contact damping K̂ · round trip; 0 turns "
                                       "it off", lo=0.0)
    matched_damping_max: float = fld(3.0, "matched: cap on the contact damping (force per deg/s); "
                                     "keep below 2 M_n / dt (5 at Table II, 1 ms)", lo=0.0)
    matched_contact_force: float = fld(0.5, "matched: received slave force (force units, pushing "
                                       "back) at which the prediction is fully on; it fades in "
                                       "linearly from 0", lo=0.0, lo_open=True)
    matched_slave_cutoff_factor: float = fld(2.0, "matched: low-pass cut-off of the master force "
                                             "the slave receives, ω_c = factor / round trip",
                                             lo=0.0, lo_open=True)


@dataclass(frozen=True)
class OperatorConfig:
    """The operator model (43) on the master."""
    kind: str = fld("table1", "desired-position profile: Table I, a constant push, a script of "
                              "(t, x_h) points, or none", choices=("table1", "constant", "script", "none"))
    stiffness: float = fld(1.0, "operator stiffness K_h (per degree)", lo=0.0)
    damping: float = fld(0.5, "operator damping D_h (per deg/s)", lo=0.0)
    target_deg: float = fld(5.76, "constant push: desired position (kind=constant)")
    start_s: float = fld(4.0, "constant push: operator on from this time", lo=0.0)
    stop_s: float = fld(14.0, "constant push: operator off from this time", lo=0.0)
    script: list = fld([[4.0, 0.0], [6.0, 5.0], [12.0, 5.0], [14.0, 0.0]],
                       "script: [[t_s, x_h_deg], ...] interpolated linearly, operator on between the "
                       "first and last time")
    scale: float = fld(1.0, "the desired position x_h is the profile's times this (per joint of "
                       "an arm, so its joints differ)")
    phase_s: float = fld(0.0, "the profile runs this much later (s; per joint of an arm)")


@dataclass(frozen=True)
class EnvConfig:
    """The environment on the slave: a unilateral Kelvin-Voigt wall."""
    wall_position: float = fld(3.0, "wall position x_e (deg)")
    stiffness: float = fld(200.0, "wall stiffness K_e (per degree)", lo=0.0)
    damping: float = fld(0.05, "wall damping D_e (per deg/s)", lo=0.0)


ARM_LOAD_MODELS = ("none", "gravity", "dynamics")     # common.control.load


@dataclass(frozen=True)
class ArmConfig:
    """The coupled rigid-body arm (docs/coupled-arm.md): with a URDF, a side of `joints` joints
    is that arm rather than independent joints, in simulation its plant and on every side the
    model its modelled load comes from."""
    urdf: str = fld("", "URDF of the arm, one revolute joint per side joint (\"\" = independent "
                        "joints; sim/data/arm7.urdf is the 7-DOF one shipped)")
    gravity: bool = fld(True, "gravity acts on the arm (the simulated plant and the model)")
    load_model: str = fld("dynamics", "what each side subtracts at its estimators' input and "
                          "(gravity only) feeds forward into its command: none, gravity (with "
                          "friction), or dynamics (also the arm's inertial coupling and Coriolis "
                          "torques over each step's own interval)", choices=ARM_LOAD_MODELS)
    home_deg: list = fld([], "the pose (deg per joint) the controller's zero is, and the one "
                              "the units are matched at ([] = the arm's default working pose)")


@dataclass(frozen=True)
class IdentifiedConfig:
    """A motor's identified model (`teleop can identify`), SI at the joint as the controller sees
    it (rad = deg / can.position_deg_per_rad). With gains.derive = "identified" the nominal
    model and the gains come from it (common.control.derive, docs/real-motors.md)."""
    inertia_kg_m2: float = fld(0.0, "identified inertia J (kg·m²; 0: none identified)", lo=0.0)
    damping_nm_s_rad: float = fld(0.0, "identified viscous friction b (N·m·s/rad)", lo=0.0)
    coulomb_nm: float = fld(0.0, "identified Coulomb friction F_c (N·m)", lo=0.0)


GAIN_SOURCES = ("table2", "identified")


@dataclass(frozen=True)
class GainsConfig:
    """Where the nominal model and the gains come from."""
    derive: str = fld("table2", "table2: the keys as set (the paper's Table II by default); "
                      "identified: nominal.* from [identified] and every gain scaled from Table II "
                      "so the paper's closed-loop bandwidths are kept (keys set in a file or by "
                      "--set still win)", choices=GAIN_SOURCES)
