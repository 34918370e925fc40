"""The MIT protocol's config keys (in `[can]`, `common.config.can` composes them) and their
checks (pure: no python-can)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from common.config.fields import fld
from common.errors import ConfigError
from common.motors.protocols.mit import codec as mit
from common.motors.protocols.mit.codec import PROFILES

TORQUE_ROUNDING = ("truncate", "nearest", "dither")      # codec.torque_to_send


@dataclass(frozen=True)
class MitKeys:
    """An MIT drive: its model profile and ranges, ids, and how torques are packed."""
    profile: str = fld("dm-j4310", "MIT model profile (ranges and vendor framing)",
                       choices=tuple(PROFILES))
    p_max_rad: float = fld(0.0, "MIT position range ±P_MAX (0: the profile's)", lo=0.0)
    v_max_rad_s: float = fld(0.0, "MIT velocity range ±V_MAX (0: the profile's)", lo=0.0)
    t_max_nm: float = fld(0.0, "MIT torque range ±T_MAX (0: the profile's)", lo=0.0)
    kp_max: float = fld(0.0, "MIT kp range (0: the profile's)", lo=0.0)
    kd_max: float = fld(0.0, "MIT kd range (0: the profile's)", lo=0.0)
    motor_id: int = fld(1, "MIT motor (ESC) id", lo=0, hi=0x7FF)
    reply_id: int = fld(-1, "MIT reply arbitration id (-1: the profile's: Damiao id+0x10, "
                        "CubeMars/Katz 0x000, MyActuator 0x500+id)", lo=-1, hi=0x7FF)
    registers_readable: bool = fld(True, "the drive answers register reads over 0x7FF (Damiao's "
                                   "firmware); false for one that cannot (CubeMars MIT "
                                   "firmware): its ranges are not checked before an enable, "
                                   "and a run says so once")
    unwrap_position: bool = fld(True, "unwrap the MIT position that wraps at ±P_MAX")
    drive_timeout_ms: float = fld(0.0, "Damiao: write the drive's own TIMEOUT register at "
                                  "enable (ms; 0: leave it)", lo=0.0)
    torque_rounding: str = fld("dither", "MIT torque field (12 bit, the drive truncates): "
                               "'truncate' sends the command as is (decodes up to 1 LSB low, "
                               "0 N·m as -0.5 LSB), 'nearest' rounds to the nearest level, "
                               "'dither' carries each frame's quantisation error into the next "
                               "(no mean bias)", choices=TORQUE_ROUNDING)


def check(c: Any) -> None:
    """The keys across each other: the torque clamp within the profile's range, and replies on
    another id than commands."""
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


def mit_profile(c: Any) -> mit.MitProfile:
    """The configured profile with the config's range overrides."""
    return mit.PROFILES[c.profile].with_limits(p_max=c.p_max_rad, v_max=c.v_max_rad_s,
                                               t_max=c.t_max_nm, kp_max=c.kp_max,
                                               kd_max=c.kd_max)


def mit_reply_id(c: Any, prof: mit.MitProfile) -> int:
    return c.reply_id if c.reply_id >= 0 else prof.reply_id(c.motor_id)
