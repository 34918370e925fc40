"""ODrive CANSimple (firmware 0.6.x and 0.5.x; CAN.md §2) in torque control.

`codec` (frames), `driver` (one axis), `tools` (scan, zero), `drive` (the simulated axis's
frame handling). An arm of ODrives is one axis per joint. Imported on first use.
"""

from __future__ import annotations

from typing import Any

from common.motors.protocols import Protocol, loaded, on_use

PKG = __name__


def _frames(poll: bool) -> tuple:
    from common.motors.busload import FrameSpec
    torque, estimates = FrameSpec(8), FrameSpec(8)
    return (torque, FrameSpec(8, remote=True), estimates) if poll else (torque, estimates)


def _joint_frames(c: Any) -> tuple:
    """Set_Input_Torque and the cyclic Encoder_Estimates (and the RTR request when polled)."""
    return _frames(c.odrive_poll_encoder)


def _load_table() -> tuple:
    return (("ODrive torque + encoder", _frames(False), False),)     # CANSimple is classic CAN


def _check_keys(c: Any) -> None:
    """Its keys are typed and ranged by the config's fields; nothing across them to check."""


def _disable_frames(c: Any) -> list:
    from common.motors.protocols.odrive import codec
    return [codec.set_axis_state(c.node_id, codec.AxisState.IDLE)]


def _drive_watchdog_s(c: Any) -> float:
    """Set on the drive itself (odrivetool); the simulated axis's is can.sim.timeout_s."""
    return c.sim.timeout_s


PROTOCOL = Protocol(
    name="odrive", title="ODrive", id_key="node_id", summary="ODrive CANSimple axes",
    actuator=on_use(f"{PKG}.driver", "OdriveMotor"), joint_frames=_joint_frames,
    fd_capable=lambda c: False, load_table=_load_table,
    scan_arguments=on_use(f"{PKG}.tools", "scan_arguments"), scan=on_use(f"{PKG}.tools", "scan"),
    zero=on_use(f"{PKG}.tools", "zero"), check_registers=lambda cfg: None,
    keys=loaded(f"{PKG}.keys", "OdriveKeys"), check_keys=_check_keys,
    drive=loaded(f"{PKG}.drive", "OdriveDrive"),
    disable_frames=_disable_frames, drive_watchdog_s=_drive_watchdog_s,
    no_set_ids="an ODrive's node id is not set over CAN here: set axis0.config.can.node_id "
               "with odrivetool, then save_configuration()",
    motor_file="deploy/master-can-odrive.toml")
