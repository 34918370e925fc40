"""ODrive CANSimple (firmware 0.6.x, with the 0.5.x heartbeat/error variants) as a pure codec.

Spec: `shared/spec/CAN.md` §2. Arbitration id ``node_id << 5 | cmd_id``; little-endian payloads,
float32 values; "Get_" messages are cyclic or answered to an RTR request. Only what torque
control needs: bring-up (Clear_Errors, Set_Controller_Mode, Set_Axis_State), Set_Input_Torque,
Encoder_Estimates, Heartbeat, Get_Error, Get_Temperature, Get_Torques, Get_Iq, Estop, and the
watchdog error bits. Units are the drive's: turns, turns/s, N·m. The payloads' packing is the
control core's (`common/core/src/can_odrive.rs`); this module says which command carries which.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

from common import _core
from common.motors.frame import Frame

VERSIONS = ("0.6", "0.5")
DLC = _core.ODRIVE_DLC


class Cmd(IntEnum):
    GET_VERSION = 0x00
    HEARTBEAT = 0x01
    ESTOP = 0x02
    GET_ERROR = 0x03              # 0.5: Get_Motor_Error
    SET_AXIS_STATE = 0x07
    GET_ENCODER_ESTIMATES = 0x09
    SET_CONTROLLER_MODE = 0x0B
    SET_INPUT_POS = 0x0C
    SET_INPUT_VEL = 0x0D
    SET_INPUT_TORQUE = 0x0E
    SET_LIMITS = 0x0F
    GET_IQ = 0x14
    GET_TEMPERATURE = 0x15        # 0.5: Get_Sensorless_Estimates
    REBOOT = 0x16
    GET_BUS_VOLTAGE_CURRENT = 0x17
    CLEAR_ERRORS = 0x18
    GET_TORQUES = 0x1C            # 0.5: Get_ADC_Voltage


class AxisState(IntEnum):
    UNDEFINED = 0
    IDLE = 1
    FULL_CALIBRATION_SEQUENCE = 3
    CLOSED_LOOP_CONTROL = 8


class ControlMode(IntEnum):
    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3


class InputMode(IntEnum):
    INACTIVE = 0
    PASSTHROUGH = 1
    TORQUE_RAMP = 6


# 0.6 ODriveError bits (ros_odrive odrive_enums.h); 0.5.6 Axis_Error watchdog bit (DBC VAL_)
ERRORS_06 = {
    0x00000001: "INITIALIZING", 0x00000002: "SYSTEM_LEVEL", 0x00000004: "TIMING_ERROR",
    0x00000008: "MISSING_ESTIMATE", 0x00000010: "BAD_CONFIG", 0x00000020: "DRV_FAULT",
    0x00000040: "MISSING_INPUT", 0x00000100: "DC_BUS_OVER_VOLTAGE",
    0x00000200: "DC_BUS_UNDER_VOLTAGE", 0x00000400: "DC_BUS_OVER_CURRENT",
    0x00000800: "DC_BUS_OVER_REGEN_CURRENT", 0x00001000: "CURRENT_LIMIT_VIOLATION",
    0x00002000: "MOTOR_OVER_TEMP", 0x00004000: "INVERTER_OVER_TEMP",
    0x00008000: "VELOCITY_LIMIT_VIOLATION", 0x00010000: "POSITION_LIMIT_VIOLATION",
    0x01000000: "WATCHDOG_TIMER_EXPIRED", 0x02000000: "ESTOP_REQUESTED",
    0x04000000: "SPINOUT_DETECTED", 0x08000000: "BRAKE_RESISTOR_DISARMED",
    0x10000000: "THERMISTOR_DISCONNECTED", 0x40000000: "CALIBRATION_ERROR",
}
WATCHDOG_06, ESTOP_06, MOTOR_OVER_TEMP_06 = 0x01000000, 0x02000000, 0x00002000
ERRORS_05 = {0x1: "INVALID_STATE", 0x40: "MOTOR_FAILED", 0x100: "ENCODER_FAILED",
             0x200: "CONTROLLER_FAILED", 0x800: "WATCHDOG_TIMER_EXPIRED",
             0x4000: "ESTOP_REQUESTED", 0x20000: "OVER_TEMP"}
WATCHDOG_05, ESTOP_05, OVER_TEMP_05 = 0x800, 0x4000, 0x20000


def error_bits(version: str) -> dict[str, int]:
    """The watchdog / estop / over-temperature bits of this firmware's axis error word."""
    if version == "0.5":
        return {"watchdog": WATCHDOG_05, "estop": ESTOP_05, "over_temperature": OVER_TEMP_05}
    return {"watchdog": WATCHDOG_06, "estop": ESTOP_06, "over_temperature": MOTOR_OVER_TEMP_06}


def error_names(code: int, version: str = "0.6") -> str:
    """`WATCHDOG_TIMER_EXPIRED|ESTOP_REQUESTED` for a bit field, hex for unknown bits."""
    table = ERRORS_05 if version == "0.5" else ERRORS_06
    names = [n for bit, n in table.items() if code & bit]
    rest = code & ~sum(b for b in table if code & b)
    if rest:
        names.append(f"0x{rest:X}")
    return "|".join(names) or "none"


arb_id = _core.odrive_arb_id        # (node_id, cmd): node_id << 5 | cmd
split_id = _core.odrive_split_id    # arbitration id → (node_id, cmd_id)


def _frame(node_id: int, cmd: int, data: bytes) -> Frame:
    return Frame(arb_id(node_id, cmd), data)


# -- host → drive ----------------------------------------------------------------------------

def set_axis_state(node_id: int, state: int) -> Frame:
    return _frame(node_id, Cmd.SET_AXIS_STATE, _core.odrive_pack_u32(state))


def set_controller_mode(node_id: int, control_mode: int = ControlMode.TORQUE_CONTROL,
                        input_mode: int = InputMode.PASSTHROUGH) -> Frame:
    return _frame(node_id, Cmd.SET_CONTROLLER_MODE,
                  _core.odrive_pack_u32x2(control_mode, input_mode))


input_torque_data = _core.odrive_pack_f32     # Set_Input_Torque's payload: float32 N·m


def set_input_torque(node_id: int, torque_nm: float) -> Frame:
    return _frame(node_id, Cmd.SET_INPUT_TORQUE, input_torque_data(torque_nm))


def set_input_pos(node_id: int, pos_turns: float, vel_ff_turns_s: float = 0.0,
                  torque_ff_nm: float = 0.0) -> Frame:
    """Feed-forwards as i16 × 0.001, rounded half to even and clamped to the field."""
    return _frame(node_id, Cmd.SET_INPUT_POS,
                  _core.odrive_pack_input_pos(pos_turns, vel_ff_turns_s, torque_ff_nm))


def set_limits(node_id: int, velocity_limit_turns_s: float, current_limit_a: float) -> Frame:
    return _frame(node_id, Cmd.SET_LIMITS,
                  _core.odrive_pack_f32x2(velocity_limit_turns_s, current_limit_a))


def estop(node_id: int) -> Frame:
    return _frame(node_id, Cmd.ESTOP, b"")


def clear_errors(node_id: int, version: str = "0.6", identify: bool = False) -> Frame:
    return _frame(node_id, Cmd.CLEAR_ERRORS, bytes((int(identify),)) if version == "0.6" else b"")


def request(node_id: int, cmd: int) -> Frame:
    """An RTR request for a Get_ message (DLC 8, no data)."""
    return Frame(arb_id(node_id, cmd), b"", is_remote_frame=True, dlc=DLC)


# -- drive → host ----------------------------------------------------------------------------

class Heartbeat(NamedTuple):
    axis_error: int
    axis_state: int
    procedure_result: int        # 0.6 only (0 on 0.5)
    trajectory_done: bool
    motor_error_flag: bool = False       # 0.5 only
    encoder_error_flag: bool = False     # 0.5 only
    controller_error_flag: bool = False  # 0.5 only


def encode_heartbeat(node_id: int, hb: Heartbeat, version: str = "0.6") -> Frame:
    fields = (hb.axis_error, hb.axis_state, hb.procedure_result, bool(hb.trajectory_done),
              bool(hb.motor_error_flag), bool(hb.encoder_error_flag),
              bool(hb.controller_error_flag))
    return _frame(node_id, Cmd.HEARTBEAT, _core.odrive_pack_heartbeat(fields, version == "0.5"))


def decode_heartbeat(data: bytes, version: str = "0.6") -> Heartbeat:
    """The 0.6 or 0.5.6 layout (they differ after byte 4); ValueError under 8 bytes."""
    return Heartbeat._make(_core.odrive_unpack_heartbeat(data, version == "0.5"))


def _two_floats(cmd: int, name: str):
    def enc(node_id: int, a: float, b: float) -> Frame:
        return _frame(node_id, cmd, _core.odrive_pack_f32x2(a, b))

    def dec(data: bytes) -> tuple[float, float]:
        return _core.odrive_unpack_f32x2(data, name)
    return enc, dec


encode_encoder_estimates, decode_encoder_estimates = _two_floats(
    Cmd.GET_ENCODER_ESTIMATES, "encoder estimates")          # pos turns, vel turns/s
encode_temperature, decode_temperature = _two_floats(
    Cmd.GET_TEMPERATURE, "temperature")                      # FET °C, motor °C (0.6)
encode_torques, decode_torques = _two_floats(Cmd.GET_TORQUES, "torques")  # target, estimate N·m
encode_iq, decode_iq = _two_floats(Cmd.GET_IQ, "Iq")          # setpoint A, measured A


def encode_error(node_id: int, active_errors: int, disarm_reason: int) -> Frame:
    return _frame(node_id, Cmd.GET_ERROR, _core.odrive_pack_u32x2(active_errors, disarm_reason))


def decode_error(data: bytes) -> tuple[int, int]:
    """(active_errors, disarm_reason) of a 0.6 Get_Error reply."""
    return _core.odrive_unpack_u32x2(data, "Get_Error")


# -- what the simulated drive parses -----------------------------------------------------------

# what the simulated drive reads of a host frame: a short payload as padded with zeros
decode_u32 = _core.odrive_padded_u32
decode_set_controller_mode = _core.odrive_padded_u32x2
decode_f32 = _core.odrive_padded_f32


SETPOINTS = frozenset((Cmd.SET_INPUT_POS, Cmd.SET_INPUT_VEL, Cmd.SET_INPUT_TORQUE))


def feeds_watchdog(cmd: int, version: str) -> bool:
    """0.5: every frame to the node feeds it; 0.6: only the Set_Input_* setpoints (§2.5)."""
    return version == "0.5" or cmd in SETPOINTS
