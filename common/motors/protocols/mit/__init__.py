"""The MIT mini-cheetah protocol (Damiao, CubeMars AK, Katz, MyActuator; CAN.md §1).

`codec` (frames, profiles), `driver` (one motor), `arm` (N joints on their buses at once, with
the bus-load check), `registers` (Damiao's over 0x7FF), `tools` (scan, zero, regs), `ids` (set-id), `drive` (the
simulated drive's frame handling). Only the codec is imported here; the rest on first use.
"""

from __future__ import annotations

from typing import Any

from common.motors.protocols import Protocol, loaded, on_use

PKG = __name__


def _arm_check(cfg: Any, role: str) -> None:
    from common.config import joint_configs
    from common.motors.protocols.mit.arm import check_bus_load
    check_bus_load([jc.can for jc in joint_configs(cfg)], 1.0 / cfg.runtime.period_s)


def _fd_capable(c: Any) -> bool:
    from common.motors.protocols.mit.codec import FD_VENDORS
    from common.motors.protocols.mit.keys import mit_profile
    return mit_profile(c).vendor in FD_VENDORS


def _load_table() -> tuple:
    from common.motors.busload import FrameSpec
    return (("MIT (Damiao, CubeMars)", (FrameSpec(8), FrameSpec(8)), True),
            ("MIT, 6-byte reply (Katz)", (FrameSpec(8), FrameSpec(6)), True))


def _disable_frames(c: Any) -> list:
    from common.motors.protocols.mit import codec
    from common.motors.protocols.mit.keys import mit_profile
    return [codec.special_frame(mit_profile(c), c.motor_id, codec.DISABLE)]


def _drive_watchdog_s(c: Any) -> float:
    """Damiao's TIMEOUT register, written at enable from can.drive_timeout_ms."""
    return c.drive_timeout_ms / 1e3


PROTOCOL = Protocol(
    name="mit", title="MIT", id_key="motor_id",
    summary="MIT mini-cheetah drives (Damiao, CubeMars AK, Katz, MyActuator); Damiao's also "
            "speak CAN FD",
    actuator=on_use(f"{PKG}.driver", "MitMotor"), arm=on_use(f"{PKG}.arm", "make_arm"),
    arm_check=_arm_check, joint_frames=on_use(f"{PKG}.arm", "joint_frames"),
    fd_capable=_fd_capable, load_table=_load_table,
    scan_arguments=on_use(f"{PKG}.tools", "scan_arguments"), scan=on_use(f"{PKG}.tools", "scan"),
    zero=on_use(f"{PKG}.tools", "zero"), check_registers=on_use(f"{PKG}.tools", "check_registers"),
    regs=on_use(f"{PKG}.tools", "regs_command"),
    set_ids_arguments=on_use(f"{PKG}.ids", "arguments"), set_ids=on_use(f"{PKG}.ids", "set_ids"),
    reply_fields=lambda c: c.profile, keys=loaded(f"{PKG}.keys", "MitKeys"),
    check_keys=on_use(f"{PKG}.keys", "check"), drive=loaded(f"{PKG}.drive", "MitDrive"),
    disable_frames=_disable_frames, drive_watchdog_s=_drive_watchdog_s,
    motor_file="deploy/master-can-dm4310.toml")
