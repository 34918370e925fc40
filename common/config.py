"""Typed configuration: one frozen dataclass per component, one root loaded from TOML.

Every gain of the method is a key here with the default of the paper's Table II (see
`../shared/spec/ASMADO.md`); none is a literal in the algorithms. Values are in the paper's units:
position in degrees, velocity in deg/s, force in the paper's force units.

`load_config(path, overrides)` reads a TOML file, applies `KEY=VALUE` overrides on top and checks
every value; a bad key or value raises `ConfigError` with a one-line message naming it and what is
allowed.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_type_hints

from common.errors import ConfigError


def fld(default: Any, doc: str = "", lo: float | None = None, hi: float | None = None,
        choices: tuple[str, ...] | None = None, lo_open: bool = False):
    """A config field with its documentation and allowed range or choices."""
    meta = {"doc": doc, "lo": lo, "hi": hi, "choices": choices, "lo_open": lo_open}
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


MAX_JOINTS = 256                 # the wire's joint count is one byte (docs/wire.md)
ESTIMATOR_KINDS = ("dob", "asmo", "smado", "asmado")
DELAY_MODES = ("plain", "tdpa", "wave", "predict", "filtered_tdpa", "matched")
ROBUST_MODES = tuple(m for m in DELAY_MODES if m != "plain")
PLAYOUT_MODES = ("newest", "steady")
MIT_PROFILES = ("dm-j4310", "dm-j4310-48v", "dm-j4340", "dm-j6006", "dm-j8006", "dm-j8009",
                "ak10-9", "ak60-6", "ak70-10", "ak80-6", "ak80-9", "katz", "myactuator")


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


STATE_ESTIMATES = ("measured", "luenberger", "levant")   # common.control.state_estimate
FIELD_PROFILES = ("none", *MIT_PROFILES)


@dataclass(frozen=True)
class MeasurementConfig:
    """How a side senses its joint (the simulator's sensor model) and what state estimate its
    controller lives on. `preset` fills in every other key of this table from
    `MEASUREMENT_PRESETS`; a key given explicitly overrides its preset's value."""
    preset: str = fld("exact", "sensor model named after the hardware it models "
                      "(docs/real-sensors.md): exact, encoder14, encoder17, mit-dm-j4310",
                      choices=("exact", "encoder14", "encoder17", "mit-dm-j4310"))
    mode: str = fld("exact", "exact states, or quantised position with filtered velocity",
                    choices=("exact", "quantized", "realistic"))
    counts_per_rev: int = fld(16384, "encoder counts per revolution (quantized)", lo=2)
    gear_ratio: float = fld(1.0, "the encoder sits on the rotor behind this reduction: the joint "
                            "sees counts_per_rev · gear_ratio counts per revolution", lo=1.0)
    velocity_cutoff_hz: float = fld(200.0, "low-pass cut-off of the sensor's velocity (a "
                                    "filtered difference; Hz)", lo=0.0, lo_open=True)
    fields: str = fld("none", "the position and velocity reach the side through this MIT "
                      "profile's reply fields (16-bit position over ±P_MAX, 12-bit velocity "
                      "over ±V_MAX, truncated as the firmware does); none = not quantised",
                      choices=FIELD_PROFILES)
    delay_samples: int = fld(0, "age of the measurement in control samples (a CAN reply "
                             "answers the previous command)", lo=0, hi=100)
    state_estimate: str = fld("measured", "the (x1, x2) the estimators and the law use: the "
                              "measurement as is, a Luenberger extended-state observer on the "
                              "nominal model driven by the applied command, or Levant's robust "
                              "exact differentiator of the measured position",
                              choices=STATE_ESTIMATES)
    observer_bandwidth_hz: float = fld(10.0, "luenberger: the observer's triple pole (Hz)",
                                       lo=0.0, lo_open=True)
    levant_accel_bound: float = fld(2000.0, "levant: bound L on |acceleration| (deg/s²)",
                                    lo=0.0, lo_open=True)
    estimate_feeds: str = fld("all", "what the state estimate feeds: all (estimator, law and "
                              "packet) or estimators (the law and the packet keep the "
                              "measurement)", choices=("all", "estimators"))
    sigma_dead_zone_dps: float = fld(0.0, "SMADO/ASMADO: the assist (13) and the adaptive law "
                                     "(14) see σ through a dead zone of this half-width, sized "
                                     "to the sensor's noise floor (deg/s; 0 = σ itself)", lo=0.0)
    chi_boundary_layer_dps: float = fld(0.0, "ASMADO: sign(χ) of (6)–(8) becomes sat(χ/δ) "
                                        "with this δ (deg/s; 0 = the paper's sign)", lo=0.0)


# Each preset sets every key of [measurement] but `preset` (docs/real-sensors.md gives the sources;
# the dead zone on σ and the layer on χ are the values of its sweep that miss the ranking
# by the least factor).
MEASUREMENT_PRESETS: dict[str, dict[str, Any]] = {
    # the paper's plant read without error: today's default, to the bit
    "exact": {"mode": "exact", "counts_per_rev": 16384, "gear_ratio": 1.0,
              "velocity_cutoff_hz": 200.0, "fields": "none", "delay_samples": 0,
              "state_estimate": "measured", "observer_bandwidth_hz": 10.0,
              "levant_accel_bound": 2000.0, "estimate_feeds": "all",
              "sigma_dead_zone_dps": 0.0, "chi_boundary_layer_dps": 0.0},
    # a 14-bit absolute magnetic encoder on the joint (AS5047P/MT6835 class), read every sample
    "encoder14": {"mode": "quantized", "counts_per_rev": 16384, "gear_ratio": 1.0,
                  "velocity_cutoff_hz": 200.0, "fields": "none", "delay_samples": 0,
                  "state_estimate": "luenberger", "observer_bandwidth_hz": 10.0,
                  "levant_accel_bound": 2000.0, "estimate_feeds": "all",
                  "sigma_dead_zone_dps": 0.25, "chi_boundary_layer_dps": 2.0},
    # a 17-bit absolute encoder on the joint (servo-drive class)
    "encoder17": {"mode": "quantized", "counts_per_rev": 131072, "gear_ratio": 1.0,
                  "velocity_cutoff_hz": 200.0, "fields": "none", "delay_samples": 0,
                  "state_estimate": "luenberger", "observer_bandwidth_hz": 10.0,
                  "levant_accel_bound": 2000.0, "estimate_feeds": "all",
                  "sigma_dead_zone_dps": 0.1, "chi_boundary_layer_dps": 2.0},
    # Damiao DM-J4310-2EC: 14-bit rotor encoder behind 10:1, the drive's filtered-difference
    # velocity, the MIT reply's 16/12-bit fields at the factory ranges, one sample old
    "mit-dm-j4310": {"mode": "quantized", "counts_per_rev": 16384, "gear_ratio": 10.0,
                     "velocity_cutoff_hz": 200.0, "fields": "dm-j4310", "delay_samples": 1,
                     "state_estimate": "luenberger", "observer_bandwidth_hz": 10.0,
                     "levant_accel_bound": 2000.0, "estimate_feeds": "all",
                     "sigma_dead_zone_dps": 0.25, "chi_boundary_layer_dps": 2.0},
}


def _fill_measurement_preset(data: dict) -> None:
    """Fill the [measurement] keys not given from the preset's table (in place)."""
    m = data.get("measurement")
    if m is None:
        m = data["measurement"] = {}
    if not isinstance(m, dict):
        return                          # _build names the key
    preset = m.get("preset", "exact")
    if preset not in MEASUREMENT_PRESETS:
        return                          # _coerce names the key and lists the presets
    for k, v in MEASUREMENT_PRESETS[preset].items():
        m.setdefault(k, v)


@dataclass(frozen=True)
class ChannelConfig:
    """One direction of the network link: what is injected."""
    delay_ms: float = fld(0.0, "fixed one-way delay (ms)", lo=0.0)
    jitter_ms: float = fld(0.0, "extra delay drawn uniformly in [0, jitter_ms] per packet", lo=0.0)
    loss: float = fld(0.0, "mean packet loss rate", lo=0.0, hi=1.0)
    loss_model: str = fld("bernoulli", "independent losses, or bursts (Gilbert-Elliott)",
                          choices=("bernoulli", "gilbert_elliott"))
    burst_length: float = fld(3.0, "mean loss-burst length in packets (gilbert_elliott)", lo=1.0)


LINK_ALIASES = ("delay_ms", "jitter_ms", "loss", "loss_model", "burst_length")


@dataclass(frozen=True)
class LinkConfig:
    """Both directions of the link. `link.delay_ms` etc. set both directions at once."""
    m2s: ChannelConfig = field(default_factory=ChannelConfig,
                               metadata={"doc": "master → slave"})
    s2m: ChannelConfig = field(default_factory=ChannelConfig,
                               metadata={"doc": "slave → master"})
    seed: int = fld(1, "seed of the injected delay and loss", lo=0)
    timeout_ms: float = fld(50.0, "remote state older than this (beyond any injected delay and "
                                  "jitter) puts a side in safe mode",
                            lo=0.0, lo_open=True)
    session: str = fld("default", "name of this master/slave pair; pairs with different names "
                       "share one network without crosstalk (letters, digits, '-', '_', '.')")
    shared_clock: bool = fld(True, "both sides read one CLOCK_MONOTONIC (same host): ages are "
                             "exact; false: ages are estimated from round trip / 2")
    stats_window: int = fld(60000, "most recent samples kept for the delay percentiles", lo=16)
    playout: str = fld("newest", "which remote sample a side uses: the newest, or the one at a "
                       "steady lag that follows the delay's playout_quantile (a de-jitter "
                       "buffer, transport/playout.py)", choices=PLAYOUT_MODES)
    playout_quantile: float = fld(0.99, "steady playout: the lag is this quantile of the recent "
                                  "messages' delays (the share that arrive in time)",
                                  lo=0.5, hi=0.9999)
    playout_max_ms: float = fld(20.0, "most delay the steady playout adds beyond the newest "
                                "sample (ms)", lo=0.0)
    key_file: str = fld("", "file holding the pair's message-authentication key (hex, mode "
                        "0600; `teleop keygen --out FILE`); \"\" = $TELEOP_LINK_KEY, else none")
    allow_unauthenticated: bool = fld(False, "let a side reachable from beyond loopback run "
                                      "without a key (anyone who reaches it can move its motor)")
    max_remote_speed_deg_s: float = fld(0.0, "a remote state whose velocity, or position change "
                                        "since the previous one, is beyond this is rejected "
                                        "(0 = can.max_velocity_rad_s in deg/s)", lo=0.0)
    max_remote_force: float = fld(0.0, "a remote force estimate beyond this is rejected "
                                  "(0 = twice bilateral.u_max)", lo=0.0)


ZENOH_MODES = ("peer", "client")
SCOUTING = ("auto", "on", "off")
ZENOH_RUNTIMES = ("single", "zenoh")


@dataclass(frozen=True)
class ZenohConfig:
    """The Zenoh session of one process. Empty endpoint lists and scouting auto: discover peers."""
    mode: str = fld("peer", "Zenoh session mode", choices=ZENOH_MODES)
    listen: list[str] = fld([], "endpoints this process listens on, e.g. tcp/0.0.0.0:7447")
    connect: list[str] = fld([], "endpoints this process connects to, e.g. tcp/10.0.0.2:7447")
    scouting: str = fld("auto", "multicast scouting: auto = off whenever endpoints are given",
                        choices=SCOUTING)
    config_file: str = fld("", "Zenoh JSON5 file used as the base; keys set here win (\"\" = none)")
    tls_root_ca: str = fld("", "CA certificate (PEM) that peers' certificates must chain to")
    tls_cert: str = fld("", "this process's certificate (PEM), presented when listening on tls/ "
                        "(and when connecting, with tls_mtls)")
    tls_key: str = fld("", "private key (PEM) of tls_cert")
    tls_mtls: bool = fld(False, "mutual TLS: both sides present certificates")
    tls_peer_common_name: str = fld("", "mutual TLS: the other side's certificate CN; set, Zenoh "
                                    "access control lets only that peer publish the peer's "
                                    "state key and subscribe to this side's, and denies the rest")
    lowlatency: bool = fld(False, "Zenoh lowlatency transport (qos off; both sides must agree). "
                           "It writes the socket from the loop's thread: once a frozen peer's "
                           "socket buffers are full, a publish blocks until the lease ends the "
                           "session (8 joints at 2 kHz, 10-s lease: > 13 s; `teleop bench "
                           "frozen-peer`), where the default transport drops within ~1 ms")
    connect_retry_ms: int = fld(200, "retry period while a connect endpoint is not up", lo=1)
    lease_ms: int = fld(2000, "a silent link is declared dead after this", lo=100)
    rt_priority: int = fld(0, "SCHED_FIFO priority of Zenoh's own threads (receive, send, "
                           "network), e.g. 9, just below the loop's; 0 = normal scheduling",
                           lo=0, hi=99)
    runtime: str = fld("single", "Zenoh's own threads: 'single' = one worker thread runs all of "
                       "Zenoh's runtimes (receive, send, network, accept, app), 'zenoh' = Zenoh's "
                       "defaults (a pool each); the first session in a process fixes it, and a "
                       "ZENOH_RUNTIME set in the environment wins over both",
                       choices=ZENOH_RUNTIMES)
    receive: str = fld("poll", "how remote state reaches the loop: 'callback' = zenoh-python's "
                       "callback thread decodes each sample as it arrives (takes the GIL once a "
                       "sample); 'direct' = the same callback run on Zenoh's own network thread "
                       "(no Python thread between: one wake-up less a sample); 'poll' = a "
                       "RingChannel the loop thread empties at each tick (no Python thread, no "
                       "GIL hand-off; arrival stamped at the tick)",
                       choices=("callback", "direct", "poll"))
    receive_ring: int = fld(256, "receive = 'poll': samples the ring keeps between two ticks "
                            "(older ones are dropped and counted as gaps)", lo=1)
    switch_interval_us: float = fld(100.0, "sys.setswitchinterval while a link is open, so the "
                                    "receive thread gets the GIL quickly (0 = leave Python's)",
                                    lo=0.0)


@dataclass(frozen=True)
class SimConfig:
    """The in-process simulator."""
    duration_s: float = fld(20.0, "simulated time (s)", lo=0.0, lo_open=True)
    dt_s: float = fld(0.001, "control period (s)", lo=0.0, lo_open=True)
    integrator: str = fld("rk4", "plant integrator between samples", choices=("rk4", "euler"))
    substeps: int = fld(2, "integrator sub-steps per control sample", lo=1)
    seed: int = fld(0, "seed of the simulator's own randomness", lo=0)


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


ACTUATOR_KINDS = ("sim", "mit", "odrive")
SIM_CAN_FAULTS = ("none", "no_reply", "error", "over_temperature", "bus_error")
TORQUE_ROUNDING = ("truncate", "nearest", "dither")      # common.motors.mit.torque_to_send


@dataclass(frozen=True)
class ActuatorConfig:
    """Which actuator a side drives."""
    kind: str = fld("sim", "sim (the simulated plant), mit or odrive (a motor over CAN)",
                    choices=ACTUATOR_KINDS)


@dataclass(frozen=True)
class CanConfig:
    """One motor over CAN: bus, protocol, unit conversion, limits, safety and its simulator.

    Controller units are deg, deg/s and force units; the drive speaks rad, rad/s and N·m:
    position_deg = direction · rad · position_deg_per_rad − zero_offset_deg,
    torque_nm = direction · u · torque_nm_per_unit.
    """
    interface: str = fld("virtual", "python-can interface name (virtual, udp_multicast, "
                         "socketcan, pcan, …)")
    channel: str = fld("teleop-can", "python-can channel (virtual: any name; udp_multicast: a "
                       "multicast group such as 239.74.163.2; socketcan: can0)")
    bitrate: int = fld(0, "bus (CAN FD: nominal) bitrate in bit/s passed to the interface (0: "
                       "do not pass; an arm's bus-load check then assumes 1 Mbit/s)", lo=0)
    bus_options: list[str] = fld([], "extra python-can Bus arguments as KEY=VALUE "
                                 "(e.g. port=43113 for udp_multicast)")
    fd: bool = fld(False, "CAN FD frames with bit-rate switch (Damiao drives speak it; the "
                   "interface gets fd=True, and data_bitrate when bitrate is set)")
    data_bitrate: int = fld(5_000_000, "CAN FD data-phase bitrate in bit/s (with can.fd)",
                            lo=1)
    max_bus_load: float = fld(0.8, "an arm refuses to start when a bus's computed load exceeds "
                              "this fraction (common.motors.busload)", lo=0.0, lo_open=True,
                              hi=1.0)
    bus_load_stuffing: str = fld("none", "stuff bits in the bus-load model: 'none' (nominal "
                                 "frame length) or 'worst' (the ISO 11898 bound per frame)",
                                 choices=("none", "worst"))
    collect_timeout_s: float = fld(0.0, "arm: read() waits up to this for every joint's reply "
                                   "to the last command (0: take what has arrived)", lo=0.0)
    profile: str = fld("dm-j4310", "MIT model profile (ranges and vendor framing)",
                       choices=MIT_PROFILES)
    p_max_rad: float = fld(0.0, "MIT position range ±P_MAX (0: the profile's)", lo=0.0)
    v_max_rad_s: float = fld(0.0, "MIT velocity range ±V_MAX (0: the profile's)", lo=0.0)
    t_max_nm: float = fld(0.0, "MIT torque range ±T_MAX (0: the profile's)", lo=0.0)
    kp_max: float = fld(0.0, "MIT kp range (0: the profile's)", lo=0.0)
    kd_max: float = fld(0.0, "MIT kd range (0: the profile's)", lo=0.0)
    motor_id: int = fld(1, "MIT motor (ESC) id", lo=0, hi=0x7FF)
    reply_id: int = fld(-1, "MIT reply arbitration id (-1: the profile's: Damiao id+0x10, "
                        "CubeMars/Katz 0x000, MyActuator 0x500+id)", lo=-1, hi=0x7FF)
    node_id: int = fld(0, "ODrive node id", lo=0, hi=63)
    odrive_firmware: str = fld("0.6", "ODrive firmware family (heartbeat/error layouts)",
                               choices=("0.6", "0.5"))
    odrive_poll_encoder: bool = fld(False, "ODrive: RTR-request Encoder_Estimates after each "
                                    "torque command (else rely on the cyclic message)")
    torque_nm_per_unit: float = fld(0.1, "N·m at the drive per controller force unit",
                                    lo=0.0, lo_open=True)
    position_deg_per_rad: float = fld(180.0 / math.pi, "controller degrees per drive radian "
                                      "(include any gearing here)", lo=0.0, lo_open=True)
    direction: int = fld(1, "+1, or −1 if the drive's positive sense is the controller's "
                         "negative", lo=-1, hi=1)
    zero_offset_deg: float = fld(0.0, "controller position = direction·drive − this (deg)")
    unwrap_position: bool = fld(True, "unwrap the MIT position that wraps at ±P_MAX")
    max_torque_nm: float = fld(2.0, "commands are clamped to ±this at the drive",
                               lo=0.0, lo_open=True)
    max_velocity_rad_s: float = fld(20.0, "measured |velocity| above this is a safe stop",
                                    lo=0.0, lo_open=True)
    position_min_deg: float = fld(-720.0, "soft limit: controller position below this is a "
                                  "safe stop")
    position_max_deg: float = fld(720.0, "soft limit: controller position above this is a "
                                  "safe stop")
    max_temperature_c: float = fld(80.0, "reported drive temperature above this is a safe "
                                   "stop", lo=0.0)
    watchdog_timeout_s: float = fld(0.05, "host watchdog: no command() for this long while "
                                    "enabled is a safe stop", lo=0.0, lo_open=True)
    drive_timeout_ms: float = fld(0.0, "Damiao: write the drive's own TIMEOUT register at "
                                  "enable (ms; 0: leave it)", lo=0.0)
    reply_timeout_s: float = fld(0.005, "a reply (ODrive: an encoder estimate) later than this "
                                 "counts as missed", lo=0.0, lo_open=True)
    max_missed_replies: int = fld(20, "consecutive missed replies beyond this are a safe stop",
                                  lo=0)
    disable_repeats: int = fld(3, "send the disable frames this many times on every exit path "
                               "(idempotent; covers a bus that can drop a frame)", lo=1, hi=20)
    max_bus_errors: int = fld(10, "bus errors (error frames, failed sends/receives) beyond "
                              "this are a safe stop", lo=0)
    enable_timeout_s: float = fld(0.5, "enable() fails if the drive has not answered by then",
                                  lo=0.0, lo_open=True)
    send_timeout_s: float = fld(0.0005, "wait at most this for TX-queue space per frame",
                                lo=0.0)
    io_poll_s: float = fld(0.001, "the bus thread wakes at least this often to check timers",
                           lo=0.0, lo_open=True)
    io_rt_priority: int = fld(0, "SCHED_FIFO priority of the driver's CAN bus thread "
                              "(io_mode 'thread' only); 0 = normal scheduling", lo=0, hi=99)
    io_mode: str = fld("thread", "who receives from the bus: 'thread' = the driver's bus thread "
                       "(replies are decoded as they arrive, read() copies the newest); 'poll' = "
                       "the caller's thread drains the bus in read() (no GIL hand-off per frame; "
                       "the background thread only runs the host watchdog)",
                       choices=("thread", "poll"))
    udp_drop_own_frames: bool = fld(True, "udp_multicast: the kernel drops this bus's own "
                                    "frames (python-can hands each back to its sender; "
                                    "common/motors/udp_bus.py)")
    io_poll_max_frames: int = fld(64, "poll mode: at most this many frames are drained per read()",
                                  lo=1)
    io_watchdog_period_s: float = fld(0.005, "poll mode: the background thread checks the host "
                                      "watchdog this often", lo=0.0, lo_open=True)
    torque_rounding: str = fld("dither", "MIT torque field (12 bit, the drive truncates): "
                               "'truncate' sends the command as is (decodes up to 1 LSB low, "
                               "0 N·m as -0.5 LSB), 'nearest' rounds to the nearest level, "
                               "'dither' carries each frame's quantisation error into the next "
                               "(no mean bias)", choices=TORQUE_ROUNDING)
    sim_rt_priority: int = fld(0, "simulated drive: SCHED_FIFO priority of its bus thread "
                               "(it stands for hardware; 0 = normal scheduling)", lo=0, hi=99)
    sim_reply_latency_s: float = fld(0.0002, "simulated drive: delay before each reply",
                                     lo=0.0)
    sim_timeout_s: float = fld(0.05, "simulated drive: no command for this long disables it "
                               "(Damiao status 0xD, ODrive watchdog); 0: keep the last "
                               "command (CubeMars-like)", lo=0.0)
    sim_temperature_c: float = fld(35.0, "simulated drive: reported temperature", lo=0.0)
    sim_fault: str = fld("none", "simulated drive: injected fault", choices=SIM_CAN_FAULTS)
    sim_fault_after_s: float = fld(0.0, "simulated drive: inject the fault this long after "
                                   "enable", lo=0.0)
    sim_fault_temperature_c: float = fld(100.0, "simulated drive: temperature during an "
                                         "over_temperature fault", lo=0.0)
    sim_reply_dlc: int = fld(0, "simulated MIT drive: reply length 6 or 8 (0: the "
                             "profile's)", lo=0, hi=8)
    sim_inertia_kg_m2: float = fld(0.0, "simulated drive: true inertia at the drive shaft "
                                   "(kg·m²); > 0 makes the drive's plant this SI one (with "
                                   "sim_damping_nm_s_rad, sim_coulomb_nm) instead of plant.* "
                                   "in the paper's units", lo=0.0)
    sim_damping_nm_s_rad: float = fld(0.0, "simulated drive: true viscous friction (N·m·s/rad; "
                                      "with sim_inertia_kg_m2 > 0)", lo=0.0)
    sim_coulomb_nm: float = fld(0.0, "simulated drive: true Coulomb friction (N·m; with "
                                "sim_inertia_kg_m2 > 0)", lo=0.0)
    sim_wall: bool = fld(False, "simulated drive: the env wall acts on the plant")
    sim_operator: bool = fld(False, "simulated drive: the operator model (operator.*) pushes "
                             "the plant; its profile clock starts at the drive's first enable")
    sim_heartbeat_period_s: float = fld(0.1, "simulated ODrive: heartbeat period",
                                        lo=0.0, lo_open=True)
    sim_encoder_period_s: float = fld(0.001, "simulated ODrive: Encoder_Estimates period "
                                      "(0: only on request)", lo=0.0)


# -- the live streams beside the loop: Foxglove (`--live`) and ROS 2 ([ros2]); docs/foxglove.md,
# docs/ros2.md ------------------------------------------------------------------------------

@dataclass(frozen=True)
class LiveConfig:
    """The live Foxglove view of a side (`teleop master/slave/demo --live [HOST:]PORT`)."""
    rate_hz: float = fld(100.0, "the tick channel streamed at most this often (every n-th tick, "
                         "n = round(1 / (rate_hz · runtime.period_s)))", lo=0.0, lo_open=True)
    queue: int = fld(1024, "records the streaming queue holds between the loop and its thread "
                     "(the Foxglove view and the ROS 2 topic); when full, the oldest is dropped "
                     "and counted", lo=16)


@dataclass(frozen=True)
class Ros2Config:
    """`sensor_msgs/msg/JointState` on a ROS 2 graph over rmw_zenoh, from a Zenoh session of its
    own (its TLS files are the [zenoh] section's)."""
    enabled: bool = fld(False, "publish this side's joint states as a ROS 2 topic")
    rate_hz: float = fld(100.0, "messages per second at most (every n-th tick)", lo=0.0,
                         lo_open=True)
    domain_id: int = fld(0, "ROS_DOMAIN_ID of the ROS 2 graph", lo=0, hi=232)
    namespace: str = fld("/", "the node's namespace")
    node: str = fld("", "the node's name (\"\" = teleop_<role>)")
    topic: str = fld("", "the topic (\"\" = /<role>/joint_states)")
    joint_names: list[str] = fld([], "a name per joint (empty = joint0, joint1, ...)")
    mode: str = fld("peer", "mode of the ROS 2 Zenoh session", choices=("peer", "client"))
    connect: list[str] = fld(["tcp/127.0.0.1:7447"], "endpoints the ROS 2 session connects to: "
                             "the ROS 2 host's Zenoh router (rmw_zenohd listens on 7447)")
    listen: list[str] = fld([], "endpoints the ROS 2 session listens on (e.g. for a router "
                            "that connects here)")


@dataclass(frozen=True)
class RuntimeConfig:
    """The master and slave processes."""
    period_s: float = fld(0.001, "control period of the loop (s)", lo=1e-5, hi=1.0)
    duration_s: float = fld(20.0, "experiment time to run once coupled (s); 0 = until stopped",
                            lo=0.0)
    wait_for_peer_s: float = fld(30.0, "give up if the other side is not heard within this (s)",
                                 lo=0.0, lo_open=True)
    ramp_s: float = fld(0.2, "coupling gains ramp in over this time (s)", lo=0.0)
    safe_damping: float = fld(0.05, "safe mode: local damping (force per deg/s)", lo=0.0)
    hold_stiffness: float = fld(0.5, "slave safe mode: stiffness toward the held position "
                                     "(force per deg)", lo=0.0)
    linger_s: float = fld(0.3, "after the experiment ends, keep publishing this long (s) so the "
                               "other side sees the stop flag", lo=0.0)
    fault_linger_s: float = fld(0.02, "after a fault of its own, a side publishes the fault flag "
                                      "this long (s) before it ends", lo=0.0)
    guard_window_s: float = fld(0.2, "instability guard: the window its measures average over "
                                     "(s); 0 = no guard", lo=0.0)
    guard_saturation_fraction: float = fld(0.5, "instability guard: stop when the command is "
                                                "saturated more than this share of the window",
                                           lo=0.0, hi=1.0, lo_open=True)
    guard_oscillation_fraction: float = fld(0.25, "instability guard: stop when the RMS of the "
                                                  "command's high-passed part, while it "
                                                  "alternates, exceeds this share of u_max",
                                            lo=0.0, lo_open=True)
    stop_hold_s: float = fld(0.0, "before the actuator is disabled at the end of a run, hold the "
                                  "joint where it is (hold_stiffness, safe_damping) this long (s)",
                             lo=0.0)
    stop_max_drop_deg: float = fld(2.0, "during the stop hold, warn when the joint moves more than "
                                        "this from where it was held (deg)", lo=0.0, lo_open=True)
    rt_priority: int = fld(10, "SCHED_FIFO priority of the loop thread (0 = do not ask)", lo=0, hi=99)
    cpu: int = fld(-1, "pin the process to this CPU (-1 = no pinning)", lo=-1)
    lock_memory: bool = fld(True, "mlockall the process memory when allowed")
    gc: str = fld("freeze", "garbage collector during the loop", choices=("freeze", "disable", "default"))
    spin_us: float = fld(0.0, "busy-wait at most this much (µs) before each deadline for a "
                         "sharp wake-up (0 = sleep to the deadline: on a quiet host the wake-up "
                         "is 20-40 µs late, steadily, and the spin costs ~0.04 of a core; "
                         "docs/design.md, the loop)", lo=0.0)
    spin_adaptive: bool = fld(True, "busy-wait only the sleep's measured wake-up latency (a "
                              "running 98th percentile, at most spin_us) instead of all of it")
    align_ticks: bool = fld(True, "put the deadlines on multiples of the period of "
                            "CLOCK_MONOTONIC, so two processes on one host tick together "
                            "and each sees the other's previous sample, every tick")
    switch_interval_s: float = fld(1e-4, "sys.setswitchinterval: how soon the loop thread gets "
                                         "the GIL back from the logger", lo=1e-6)
    log_dir: str = fld("out/logs", "where the MCAP log of each process goes")
    log_flush_interval_s: float = fld(0.5, "close an MCAP chunk this often (bounds the loss on a "
                                           "crash)", lo=0.01)
    log_queue: int = fld(20000, "messages the log queue holds before it drops (counted)", lo=100)


@dataclass(frozen=True)
class Config:
    """The whole resolved configuration. `joints` > 1: a side drives an arm, joint i with the
    shared settings plus the dotted overrides of `joint[i]` (`joint_configs` resolves them)."""
    joints: int = fld(1, "joints per side (an arm); every joint inherits the shared settings",
                      lo=1, hi=MAX_JOINTS)
    joint: list[dict] = fld([], "per-joint overrides, one table per joint (a TOML [[joint]] array of "
                      "tables of dotted keys such as plant.mass or can.motor_id); fewer tables "
                      "than joints: the rest inherit everything")
    nominal: NominalConfig = field(default_factory=NominalConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    bilateral: BilateralConfig = field(default_factory=BilateralConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    measurement: MeasurementConfig = field(default_factory=MeasurementConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    can: CanConfig = field(default_factory=CanConfig)
    arm: ArmConfig = field(default_factory=ArmConfig)
    identified: IdentifiedConfig = field(default_factory=IdentifiedConfig)
    gains: GainsConfig = field(default_factory=GainsConfig)
    live: LiveConfig = field(default_factory=LiveConfig)
    ros2: Ros2Config = field(default_factory=Ros2Config)


def _is_section(tp: Any) -> bool:
    return dataclasses.is_dataclass(tp)


def _coerce(key: str, value: Any, tp: Any, meta: dict) -> Any:
    """Convert a TOML or CLI value to the field's type and check its range."""
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"config key {key!r}: expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (
                isinstance(value, float) and not value.is_integer()):
            raise ConfigError(f"config key {key!r}: expected an integer, got {value!r}")
        value = int(value)
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key {key!r}: expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"config key {key!r}: expected a finite number, got {value!r}")
    elif tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key {key!r}: expected a string, got {value!r}")
    elif getattr(tp, "__origin__", None) is list:
        if not isinstance(value, list):
            raise ConfigError(f"config key {key!r}: expected a list, got {value!r}")
        return list(value)
    choices = meta.get("choices")
    if choices and value not in choices:
        raise ConfigError(f"config key {key!r}: {value!r} is not one of {', '.join(choices)}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        op = ">" if meta.get("lo_open") else "≥"
        raise ConfigError(f"config key {key!r}: {value!r} is out of range (must be {op} {lo})")
    if hi is not None and value > hi:
        raise ConfigError(f"config key {key!r}: {value!r} is out of range (must be ≤ {hi})")
    return value


def _build(cls: type, data: dict, prefix: str) -> Any:
    """Build dataclass `cls` from a nested dict, rejecting unknown keys."""
    if not isinstance(data, dict):
        raise ConfigError(f"config key {prefix!r}: expected a table, got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        allowed = ", ".join(sorted(fields))
        where = f"in [{prefix}]" if prefix else "at top level"
        raise ConfigError(f"unknown config key {unknown[0]!r} {where}; allowed: {allowed}")
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name in data:
            tp = hints[name]
            if _is_section(tp):
                kwargs[name] = _build(tp, data[name], key)
            else:
                kwargs[name] = _coerce(key, data[name], tp, dict(f.metadata))
    return cls(**kwargs)


def to_dict(obj: Any) -> dict:
    """The configuration as a nested dict of plain values."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        out[f.name] = to_dict(v) if dataclasses.is_dataclass(v) else v
    return out


def parse_value(text: str) -> Any:
    """A CLI value: a TOML literal where it parses as one, else the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _set_nested(data: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"config key {key!r}: {p!r} is a value, not a table")
        node = nxt
    node[parts[-1]] = value


def _expand_link_aliases(data: dict) -> dict:
    """`link.delay_ms` (and jitter_ms, loss, burst_length) set both directions."""
    link = data.get("link")
    if isinstance(link, dict):
        for alias in LINK_ALIASES:
            if alias in link:
                v = link.pop(alias)
                for d in ("m2s", "s2m"):
                    ch = link.setdefault(d, {})
                    if isinstance(ch, dict):
                        ch.setdefault(alias, v)
    return data


def apply_overrides(data: dict, overrides: list[str] | tuple[str, ...]) -> dict:
    """Apply `KEY=VALUE` strings to a nested dict (later ones win)."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. env.stiffness=2000")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ConfigError(f"--set {item!r}: empty key")
        value = parse_value(text.strip())
        if key.startswith("link.") and key.split(".", 1)[1] in LINK_ALIASES:
            alias = key.split(".", 1)[1]
            for d in ("m2s", "s2m"):
                _set_nested(data, f"link.{d}.{alias}", value)
        else:
            _set_nested(data, key, value)
    return data


def from_dict(data: dict) -> Config:
    """Check and build a Config from a nested dict."""
    data = _expand_link_aliases(data)
    _fill_measurement_preset(data)
    cfg = _build(Config, data, "")
    _cross_check(cfg)
    return cfg


def from_flat(flat: dict[str, Any]) -> Config:
    """Check and build a Config from dotted keys (``{"env.stiffness": 200.0, ...}``), the form
    a side's log keeps its resolved configuration in."""
    data: dict = {}
    for key, value in flat.items():
        _set_nested(data, key, value)
    return from_dict(data)


def _paths(paths: Any) -> list[Path]:
    if paths is None:
        return []
    if isinstance(paths, (str, Path)):
        return [Path(paths)]
    return [Path(p) for p in paths]


def _read_toml(p: Path) -> dict:
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError as err:
        raise ConfigError(f"config file {str(p)!r} not found") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config file {str(p)!r} is not valid TOML: {err}") from err
    except OSError as err:
        raise ConfigError(f"config file {str(p)!r} cannot be read: {err.strerror}") from err


def _merge(into: dict, data: dict, source: str, sources: dict[str, str], prefix: str = "") -> None:
    """Merge `data` into `into` key by key (tables recursively, values and lists replaced),
    recording `source` for every leaf key it sets."""
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict) and isinstance(into.get(k, {}), dict):
            _merge(into.setdefault(k, {}), v, source, sources, key)
        else:
            into[k] = v
            sources[key] = source


def load_layers(paths: Any = None, overrides: list[str] | tuple[str, ...] = ()
                ) -> tuple[Config, dict[str, str]]:
    """The configuration from TOML files applied in order (a later file wins key by key), then
    `KEY=VALUE` overrides; and where each key's value came from: ``default``,
    ``file PATH`` or ``--set``."""
    data: dict = {}
    sources: dict[str, str] = {}
    for p in _paths(paths):
        _merge(data, _expand_link_aliases(_read_toml(p)), f"file {p}", sources)
    over: dict = {}
    apply_overrides(over, overrides)
    _merge(data, over, "--set", sources)
    cfg = from_dict(data)
    if cfg.gains.derive == "identified":
        # derived here, where it is known which keys a file or --set chose (those win); a
        # config read back from a log (from_flat) holds the derived values and is not re-derived
        from common.control.derive import derived_keys
        got = {k: v for k, v in derived_keys(cfg).items() if k not in sources}
        for key, (value, how) in got.items():
            _set_nested(data, key, value)
            sources[key] = how
        cfg = from_dict(data)
    return cfg, {k: sources.get(k, "default") for k in all_keys(cfg)}


def load_config(path: Any = None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Read TOML files (none, one path or a list; later files win), apply overrides, check
    everything."""
    return load_layers(path, overrides)[0]


def with_overrides(cfg: Config, overrides: list[str] | tuple[str, ...]) -> Config:
    """A copy of `cfg` with `KEY=VALUE` overrides applied and checked.

    An override of `measurement.preset` replaces the measurement keys that still hold the old
    preset's values (a key set to a value of its own stays)."""
    data = to_dict(cfg)
    if any(o.split("=", 1)[0].strip() == "measurement.preset" for o in overrides):
        old = MEASUREMENT_PRESETS[cfg.measurement.preset]
        m = data["measurement"]
        for k, v in old.items():
            if m.get(k) == v:
                del m[k]
    return from_dict(apply_overrides(data, overrides))


def _cross_check(cfg: Config) -> None:
    if cfg.estimator.phi_max < cfg.estimator.adapt_floor:
        raise ConfigError(f"config key 'estimator.phi_max': {cfg.estimator.phi_max} is below "
                          f"estimator.adapt_floor = {cfg.estimator.adapt_floor}")
    for d in ("m2s", "s2m"):
        ch = getattr(cfg.link, d)
        if ch.loss_model == "gilbert_elliott" and 0.0 < ch.loss < 1.0:
            need = ch.loss / (1.0 - ch.loss)
            if ch.burst_length < need:
                raise ConfigError(f"config key 'link.{d}.burst_length': {ch.burst_length} is too "
                                  f"short for loss {ch.loss} (must be ≥ {need:.3g})")
    _check_link(cfg)
    if cfg.runtime.period_s * 1e3 >= cfg.link.timeout_ms:
        raise ConfigError(f"config key 'runtime.period_s': {cfg.runtime.period_s} s is not below "
                          f"link.timeout_ms = {cfg.link.timeout_ms} ms, so every remote state "
                          f"would count as lost; shorten the period or raise the timeout")
    pts = cfg.operator.script
    if not pts or not all(isinstance(q, list) and len(q) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in q) for q in pts):
        raise ConfigError(f"config key 'operator.script': {pts!r} must be a list of [t_s, x_h_deg] pairs")
    ts = [q[0] for q in pts]
    if ts != sorted(ts):
        raise ConfigError(f"config key 'operator.script': times {ts} must be increasing")
    _check_can(cfg.can)
    joint_configs(cfg)
    if cfg.operator.stop_s < cfg.operator.start_s:
        raise ConfigError(f"config key 'operator.stop_s': {cfg.operator.stop_s} is before "
                          f"operator.start_s = {cfg.operator.start_s}")


SESSION_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")
ENDPOINT_RE = re.compile(r"(tcp|udp|tls|quic|ws|unixsock-stream)/\S+")


def _check_link(cfg: Config) -> None:
    """Session name and Zenoh settings; file existence is checked when a link opens."""
    if not SESSION_RE.fullmatch(cfg.link.session):
        raise ConfigError(f"config key 'link.session': {cfg.link.session!r} is not a session name "
                          f"(1-64 letters, digits, '-', '_' or '.')")
    z = cfg.zenoh
    for name in ("listen", "connect"):
        for ep in getattr(z, name):
            if not isinstance(ep, str) or not ENDPOINT_RE.fullmatch(ep):
                raise ConfigError(f"config key 'zenoh.{name}': {ep!r} is not a Zenoh endpoint "
                                  f"(expected e.g. tcp/127.0.0.1:7447)")
    if z.scouting == "off" and not (z.listen or z.connect or z.config_file):
        raise ConfigError("config key 'zenoh.scouting': 'off' with no zenoh.listen or "
                          "zenoh.connect endpoint leaves nothing to connect to")
    if z.mode == "client" and z.listen:
        raise ConfigError(f"config key 'zenoh.listen': a client does not listen, got {z.listen!r}"
                          f" (use zenoh.mode = \"peer\" or drop the endpoints)")
    if any(ep.startswith("tls/") for ep in z.listen) or (z.tls_mtls and z.connect):
        for key in ("tls_cert", "tls_key"):
            if not getattr(z, key):
                raise ConfigError(f"config key 'zenoh.{key}' is needed to listen on tls/ "
                                  f"(or to connect with zenoh.tls_mtls)")
    if any(ep.startswith("tls/") for ep in z.connect) or z.tls_mtls:
        if not z.tls_root_ca:
            raise ConfigError("config key 'zenoh.tls_root_ca' is needed to connect to tls/ "
                              "endpoints (or for zenoh.tls_mtls)")
    if z.tls_peer_common_name and not z.tls_mtls:
        raise ConfigError(f"config key 'zenoh.tls_peer_common_name': "
                          f"{z.tls_peer_common_name!r} needs zenoh.tls_mtls = true (the peer's "
                          f"certificate names it)")
    if bool(z.tls_cert) != bool(z.tls_key):
        raise ConfigError("config keys 'zenoh.tls_cert' and 'zenoh.tls_key' go together: "
                          f"got tls_cert={z.tls_cert!r}, tls_key={z.tls_key!r}")
def _check_can(c: CanConfig) -> None:
    if c.direction not in (1, -1):
        raise ConfigError(f"config key 'can.direction': {c.direction} must be 1 or -1")
    if c.position_min_deg >= c.position_max_deg:
        raise ConfigError(f"config key 'can.position_min_deg': {c.position_min_deg} is not "
                          f"below can.position_max_deg = {c.position_max_deg}")
    if c.sim_reply_dlc not in (0, 6, 8):
        raise ConfigError(f"config key 'can.sim_reply_dlc': {c.sim_reply_dlc} is not 0, 6 or 8")
    for item in c.bus_options:
        if "=" not in item or not item.split("=", 1)[0].strip():
            raise ConfigError(f"config key 'can.bus_options': {item!r} is not KEY=VALUE")
    from common.motors.mit import PROFILES       # pure module: no python-can import
    prof = PROFILES[c.profile]
    t_max = c.t_max_nm or prof.limits.t_max
    if c.max_torque_nm > t_max:
        raise ConfigError(f"config key 'can.max_torque_nm': {c.max_torque_nm} N·m exceeds the "
                          f"{c.profile} torque range ±{t_max} N·m (raise can.t_max_nm only if "
                          f"the firmware really has that range)")
    reply = c.reply_id if c.reply_id >= 0 else prof.reply_id(c.motor_id)
    if reply == prof.cmd_id(c.motor_id):
        raise ConfigError(f"config key 'can.reply_id': 0x{reply:X} equals the command id of "
                          f"motor {c.motor_id}; replies and commands need different ids")


def to_toml(cfg: Config, sources: dict[str, str] | None = None) -> str:
    """The whole resolved configuration as TOML, each key with its doc as a comment, and with
    `sources` (from `load_layers`) where its value came from."""
    lines: list[str] = ["# teleop configuration: every key with its value (defaults unless set)"]

    def emit(obj: Any, prefix: str) -> None:
        scalars, tables = [], []
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            (tables if dataclasses.is_dataclass(v) else scalars).append((f, v))
        if scalars:
            lines.append("")
            lines.append(f"[{prefix}]")
            for f, v in scalars:
                doc = f.metadata.get("doc", "")
                if sources is not None:
                    doc = f"[{sources.get(f'{prefix}.{f.name}', 'default')}] {doc}".rstrip()
                lines.append(f"{f.name} = {_toml_value(v)}" + (f"  # {doc}" if doc else ""))
        for f, v in tables:
            emit(v, f"{prefix}.{f.name}")

    lines.append(f"joints = {cfg.joints}  # {_doc(cfg, 'joints')}")
    for f in dataclasses.fields(cfg):
        if dataclasses.is_dataclass(getattr(cfg, f.name)):
            emit(getattr(cfg, f.name), f.name)
    for i, entry in enumerate(cfg.joint):
        lines.append("")
        lines.append(f"[[joint]]  # joint {i}")
        for k, v in flatten_keys(entry).items():
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def _doc(obj: Any, name: str) -> str:
    return next(f.metadata.get("doc", "") for f in dataclasses.fields(obj) if f.name == name)


def _toml_value(v: Any) -> str:
    import tomli_w
    return tomli_w.dumps({"v": v}).split("=", 1)[1].strip()


def all_keys(cfg: Config | None = None) -> list[str]:
    """Every dotted key of the configuration."""
    d = to_dict(cfg or Config())
    out: list[str] = []

    def walk(node: dict, prefix: str) -> None:
        for k, v in node.items():
            key = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                walk(v, key)
            else:
                out.append(key)
    walk(d, "")
    return out


# -- joints of an arm ---------------------------------------------------------------------------

# What a joint may set for itself: its actuator, plant, model, gains, wall and operator. The rest
# (timing, link, estimator kind, delay mode, measurement) is one setting of the side, because the
# step runs over all joints at once and one message carries them.
JOINT_SECTIONS = ("nominal", "plant", "estimator", "bilateral", "operator", "env", "can")
JOINT_SHARED_KEYS = ("estimator.kind", "bilateral.delay_mode", "bilateral.robust_mode",
                     "bilateral.assumed_delay_ms", "operator.kind", "operator.script",
                     "operator.start_s", "operator.stop_s")


def flatten_keys(d: dict, prefix: str = "") -> dict[str, Any]:
    """A nested dict as dotted keys (``{"plant": {"mass": 1}}`` → ``{"plant.mass": 1}``)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten_keys(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def joint_configs(cfg: Config) -> list[Config]:
    """Each joint's whole configuration (`joints` = 1, no entries): the shared settings with
    `joint[i]`'s overrides on top. A bad entry raises ConfigError naming ``joint[i].key``."""
    if len(cfg.joint) > cfg.joints:
        raise ConfigError(f"config key 'joint': {len(cfg.joint)} entries for joints = "
                          f"{cfg.joints} (one [[joint]] table per joint at most)")
    if cfg.joints == 1 and not cfg.joint:
        return [cfg]
    base = to_dict(cfg)
    base["joints"], base["joint"] = 1, []
    out: list[Config] = []
    for i in range(cfg.joints):
        entry = cfg.joint[i] if i < len(cfg.joint) else {}
        where = f"joint[{i}]"
        if not isinstance(entry, dict):
            raise ConfigError(f"config key {where!r}: expected a table of dotted keys, got {entry!r}")
        flat = flatten_keys(entry)
        for key in flat:
            section = key.split(".", 1)[0]
            if section not in JOINT_SECTIONS or "." not in key:
                raise ConfigError(f"config key '{where}.{key}': not a per-joint key (a joint "
                                  f"sets keys of {', '.join(JOINT_SECTIONS)})")
            if key in JOINT_SHARED_KEYS:
                raise ConfigError(f"config key '{where}.{key}': shared by all joints; set it "
                                  f"once, outside [[joint]]")
        # the entry's own keys checked with their joint's name in every message
        _build(Config, {k: v for k, v in entry.items()}, where)
        data = _deep_copy(base)
        for key, v in flat.items():
            _set_nested(data, key, v)
        try:
            jc = _build(Config, data, "")
            _cross_check_joint(jc)
        except ConfigError as err:
            raise ConfigError(f"{where}: {err}") from None
        out.append(jc)
    return out


def _deep_copy(d: dict) -> dict:
    return {k: (_deep_copy(v) if isinstance(v, dict) else (list(v) if isinstance(v, list) else v))
            for k, v in d.items()}


def _cross_check_joint(cfg: Config) -> None:
    """The checks of one joint's own values (the shared ones were checked on the side)."""
    if cfg.estimator.phi_max < cfg.estimator.adapt_floor:
        raise ConfigError(f"config key 'estimator.phi_max': {cfg.estimator.phi_max} is below "
                          f"estimator.adapt_floor = {cfg.estimator.adapt_floor}")
    _check_can(cfg.can)
