"""The MIT mini-cheetah protocol (Damiao, CubeMars AK, Katz, MyActuator; CAN.md §1).

`codec` (frames, profiles), `driver` (one motor), `arm` (N joints on their buses at once, with
the bus-load check), `registers` (Damiao's over 0x7FF), `tools` (scan, zero, regs), `ids` (set-id), `drive` (the
simulated drive's frame handling). Only the codec is imported here; the rest on first use.
"""

from __future__ import annotations

from typing import Any

from common.motors.protocols import Protocol


def _actuator(cfg: Any, role: str) -> Any:
    from common.motors.protocols.mit.driver import MitMotor
    return MitMotor(cfg, role)


def _arm(cfg: Any, role: str) -> Any:
    from common.motors.protocols.mit.arm import make_arm
    return make_arm(cfg, role)


def _arm_check(cfg: Any, role: str) -> None:
    from common.config import joint_configs
    from common.motors.protocols.mit.arm import check_bus_load
    check_bus_load([jc.can for jc in joint_configs(cfg)], 1.0 / cfg.runtime.period_s)


def _joint_frames(c: Any) -> tuple:
    from common.motors.protocols.mit.arm import joint_frames
    return joint_frames(c)


def _fd_capable(c: Any) -> bool:
    from common.motors.protocols.mit.codec import FD_VENDORS
    from common.motors.protocols.mit.keys import mit_profile
    return mit_profile(c).vendor in FD_VENDORS


def _load_table() -> tuple:
    from common.motors.busload import FrameSpec
    return (("MIT (Damiao, CubeMars)", (FrameSpec(8), FrameSpec(8)), True),
            ("MIT, 6-byte reply (Katz)", (FrameSpec(8), FrameSpec(6)), True))


def _scan_arguments(p: Any) -> None:
    from common.motors.protocols.mit import tools
    tools.scan_arguments(p)


def _scan(bus: Any, cfg: Any, args: Any) -> tuple[str, list[dict]]:
    from common.motors.protocols.mit import tools
    return tools.scan(bus, cfg, args)


def _zero(bus: Any, cfg: Any, wait_s: float, write: bool) -> tuple[float, dict]:
    from common.motors.protocols.mit import tools
    return tools.zero(bus, cfg, wait_s, write)


def _check_registers(cfg: Any) -> Any:
    from common.motors.protocols.mit import tools
    return tools.check_registers(cfg)


def _regs(args: Any, cfg: Any) -> int:
    from common.motors.protocols.mit import tools
    return tools.regs_command(args, cfg)


def _set_ids_arguments(p: Any) -> None:
    from common.motors.protocols.mit import ids
    ids.arguments(p)


def _set_ids(args: Any, cfg: Any) -> int:
    from common.motors.protocols.mit import ids
    return ids.set_ids(args, cfg)


def _keys() -> type:
    from common.motors.protocols.mit.keys import MitKeys
    return MitKeys


def _check_keys(c: Any) -> None:
    from common.motors.protocols.mit.keys import check
    check(c)


def _drive() -> type:
    from common.motors.protocols.mit.drive import MitDrive
    return MitDrive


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
    actuator=_actuator, arm=_arm, arm_check=_arm_check, joint_frames=_joint_frames,
    fd_capable=_fd_capable, load_table=_load_table, scan_arguments=_scan_arguments, scan=_scan,
    zero=_zero, check_registers=_check_registers, regs=_regs, set_ids_arguments=_set_ids_arguments,
    set_ids=_set_ids, reply_fields=lambda c: c.profile, keys=_keys, check_keys=_check_keys,
    drive=_drive, disable_frames=_disable_frames, drive_watchdog_s=_drive_watchdog_s,
    motor_file="deploy/master-can-dm4310.toml")
