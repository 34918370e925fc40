"""`[measurement]`: how a side senses its joint (the simulator's sensor model) and which state
estimate its controller lives on (`sim.models`, `common.control.state_estimate`), with the
presets named after the hardware they model (docs/real-sensors.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from common.config.fields import fld
from common.motors.protocols.mit.codec import PROFILES     # pure: no python-can

STATE_ESTIMATES = ("measured", "luenberger", "levant")   # common.control.state_estimate
FIELD_PROFILES = ("none", *PROFILES)        # the MIT reply fields of that profile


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
                      "over ±V_MAX, truncated as the firmware does; at can.p_max_rad and "
                      "can.v_max_rad_s when it is can.profile); none = not quantised",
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
# what the presets share: a sensor sampled every tick through the 200 Hz velocity filter
_SAMPLED = {"velocity_cutoff_hz": 200.0, "delay_samples": 0, "observer_bandwidth_hz": 10.0,
            "levant_accel_bound": 2000.0, "estimate_feeds": "all", "gear_ratio": 1.0,
            "fields": "none", "chi_boundary_layer_dps": 2.0}
MEASUREMENT_PRESETS: dict[str, dict[str, Any]] = {
    # the paper's plant read without error: today's default, to the bit
    "exact": {**_SAMPLED, "mode": "exact", "counts_per_rev": 16384, "state_estimate": "measured",
              "sigma_dead_zone_dps": 0.0, "chi_boundary_layer_dps": 0.0},
    # a 14-bit absolute magnetic encoder on the joint (AS5047P/MT6835 class), read every sample
    "encoder14": {**_SAMPLED, "mode": "quantized", "counts_per_rev": 16384,
                  "state_estimate": "luenberger", "sigma_dead_zone_dps": 0.25},
    # a 17-bit absolute encoder on the joint (servo-drive class)
    "encoder17": {**_SAMPLED, "mode": "quantized", "counts_per_rev": 131072,
                  "state_estimate": "luenberger", "sigma_dead_zone_dps": 0.1},
    # Damiao DM-J4310-2EC: 14-bit rotor encoder behind 10:1, the drive's filtered-difference
    # velocity, the MIT reply's 16/12-bit fields at the factory ranges, one sample old
    "mit-dm-j4310": {**_SAMPLED, "mode": "quantized", "counts_per_rev": 16384, "gear_ratio": 10.0,
                     "fields": "dm-j4310", "delay_samples": 1, "state_estimate": "luenberger",
                     "sigma_dead_zone_dps": 0.25},
}


def fill_preset(data: dict) -> None:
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
