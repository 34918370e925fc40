"""The MIT protocol's config keys and their checks (pure: no python-can)."""

from __future__ import annotations

from typing import Any

from common.errors import ConfigError
from common.motors.protocols.mit import codec as mit
from common.motors.protocols.mit.codec import PROFILES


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
