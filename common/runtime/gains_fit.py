"""Whether a motor's gains fit it: a CAN side that runs Table II's gains on a joint whose inertia
the config knows (`identified.inertia_kg_m2`, from `teleop can identify` or a motor file's
datasheet figure) says so at start when that joint is more than `RATIO` times lighter or heavier
than the paper's, with the setting that derives its gains instead (docs/real-motors.md, "Gains
from the motor"). Pure: (config) -> a warning or "".
"""

from __future__ import annotations

from common.config import Config

RATIO = 2.0           # beyond this the paper's gains were not designed for the joint


def table2_inertia_kg_m2(cfg: Config) -> float:
    """Table II's nominal inertia M_n in SI at this config's scale (k_t · k_θ)."""
    c = cfg.can
    return Config().nominal.mass * c.torque_nm_per_unit * c.position_deg_per_rad


def gains_warning(cfg: Config) -> str:
    j = cfg.identified.inertia_kg_m2
    if cfg.actuator.kind == "sim" or cfg.gains.derive != "table2" or not j > 0:
        return ""
    ref = table2_inertia_kg_m2(cfg)
    if 1.0 / RATIO <= j / ref <= RATIO:
        return ""
    return (f"gains: Table II's gains (gains.derive = \"table2\") are the paper's {ref:.3g} kg·m² "
            f"joint's, and this motor's identified.inertia_kg_m2 is {j:.3g} kg·m² "
            f"({j / ref:.2g}×); derive them from the motor: --set gains.derive=\"identified\" "
            f"(or compose the file `teleop can identify --write FILE` makes, last)")
