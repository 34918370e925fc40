"""The simulated ODrive axis's frame handling (CAN.md §2.8): its cyclic heartbeat and encoder
estimates, RTR answers, axis states, errors and watchdog. Pure frame logic over the plant its
host class integrates (`sim.drives.host`)."""

from __future__ import annotations

import math
import time

import can

from common.config import Config
from common.motors.frame import Frame
from common.motors.protocols.odrive import codec as od


# what a host sends an axis (anything else not a request is an axis's own frame)
HOST_CMDS = frozenset((od.Cmd.ESTOP, od.Cmd.SET_AXIS_STATE, od.Cmd.SET_CONTROLLER_MODE,
                       od.Cmd.SET_INPUT_POS, od.Cmd.SET_INPUT_VEL, od.Cmd.SET_INPUT_TORQUE,
                       od.Cmd.SET_LIMITS, od.Cmd.CLEAR_ERRORS, od.Cmd.REBOOT))


class OdriveDrive:
    """An ODrive axis on CANSimple (§2.8): cyclic heartbeat/encoder, RTR answers, watchdog. A
    mixin over the simulated drive's host class (`sim.drives.host.SimCanMotor`: the plant,
    `drive_state()`, `fault_active()`, `started()`), which calls `_handle` and `_timers` and
    integrates its rotor under `law()`."""

    def __init__(self, cfg: Config, bus: can.BusABC | None = None) -> None:
        super().__init__(cfg, bus)  # type: ignore[call-arg]
        self.node = self.c.node_id
        self.version = self.c.odrive_firmware
        self.bits = od.error_bits(self.version)
        self.state = od.AxisState.IDLE
        self.control_mode = od.ControlMode.POSITION_CONTROL
        self.input_mode = od.InputMode.PASSTHROUGH
        self.input_torque = 0.0
        self.axis_error = 0
        self.disarm_reason = 0
        self.last_feed = time.perf_counter()
        self.t_max = self.c.sim.torque_limit_nm or math.inf   # the axis's own clamp, if set
        now = time.perf_counter()
        self.next_hb = now
        self.next_enc = now

    def is_enabled(self) -> bool:
        return self.state == od.AxisState.CLOSED_LOOP_CONTROL

    @property
    def address(self) -> int:
        """What tells this drive's frames from the others' on a shared bus: its node id."""
        return self.node

    @staticmethod
    def route(msg: can.Message) -> int | None:
        """The node `msg` is for, None for no drive."""
        if msg.is_extended_id or msg.is_error_frame:
            return None
        return od.split_id(msg.arbitration_id)[0]

    def _next_event_s(self) -> float:
        now = time.perf_counter()
        nxt = min(self.next_hb, self.next_enc if self.c.sim.encoder_period_s > 0 else math.inf)
        return max(0.0, nxt - now)

    def cyclic_period_s(self) -> float:
        """The heartbeat's period, or the cyclic encoder estimates' when shorter."""
        enc = self.c.sim.encoder_period_s
        return min(self.c.sim.heartbeat_period_s, enc) if enc > 0 else self.c.sim.heartbeat_period_s

    def law(self) -> tuple | None:
        """The input torque within the axis's own clamp, in closed-loop torque control."""
        if self.state != od.AxisState.CLOSED_LOOP_CONTROL or \
                self.control_mode != od.ControlMode.TORQUE_CONTROL:
            return None
        return (0.0, 0.0, 0.0, 0.0, self.input_torque, self.t_max, 0.0)

    def _disarm(self, bit: int) -> None:
        self.state = od.AxisState.IDLE
        self.axis_error |= bit
        self.disarm_reason = self.axis_error

    def _apply_fault(self, now: float) -> float:
        f = self.fault_active(now)
        if f == "error" and self.state == od.AxisState.CLOSED_LOOP_CONTROL:
            self._disarm(0x20 if self.version == "0.6" else 0x40)     # DRV_FAULT / MOTOR_FAILED
        if f == "over_temperature":
            if self.state == od.AxisState.CLOSED_LOOP_CONTROL:
                self._disarm(self.bits["over_temperature"])
            return self.c.sim.fault_temperature_c
        return self.c.sim.temperature_c

    def message(self, cmd: int, now: float) -> Frame | None:
        temp = self._apply_fault(now)
        n = self.node
        if cmd == od.Cmd.HEARTBEAT:
            return od.encode_heartbeat(n, od.Heartbeat(self.axis_error, int(self.state), 0, True),
                                       self.version)
        if cmd == od.Cmd.GET_ENCODER_ESTIMATES:
            p, v = self.drive_state()
            return od.encode_encoder_estimates(n, p / (2 * math.pi), v / (2 * math.pi))
        if cmd == od.Cmd.GET_ERROR:
            return od.encode_error(n, self.axis_error, self.disarm_reason)
        if cmd == od.Cmd.GET_TEMPERATURE and self.version == "0.6":
            return od.encode_temperature(n, temp, temp)
        if cmd == od.Cmd.GET_TORQUES and self.version == "0.6":
            return od.encode_torques(n, self.input_torque, self.tau_nm())
        return None

    def _handle(self, msg: can.Message, now: float) -> list[Frame]:
        node, cmd = od.split_id(msg.arbitration_id)
        if node != self.node or msg.is_extended_id:
            return []
        data = bytes(msg.data)
        is_request = msg.is_remote_frame or len(data) == 0
        if not is_request and cmd not in HOST_CMDS:
            return []                    # our own cyclic frames, echoed by udp_multicast
        self.received += 1
        if od.feeds_watchdog(cmd, self.version):
            self.last_feed = now
        if cmd == od.Cmd.ESTOP:
            self._disarm(self.bits["estop"])
        elif cmd == od.Cmd.CLEAR_ERRORS:
            self.axis_error = 0
            self.disarm_reason = 0
        elif cmd == od.Cmd.SET_AXIS_STATE and not is_request:
            want = od.decode_u32(data)
            if want == od.AxisState.CLOSED_LOOP_CONTROL and not self.axis_error:
                self.state = od.AxisState.CLOSED_LOOP_CONTROL
                self.enabled_at = now
                self.last_feed = now
                self.started()
            elif want == od.AxisState.IDLE:
                self.state = od.AxisState.IDLE
        elif cmd == od.Cmd.SET_CONTROLLER_MODE and not is_request:
            if self.state == od.AxisState.IDLE:
                self.control_mode, self.input_mode = od.decode_set_controller_mode(data)
        elif cmd == od.Cmd.SET_INPUT_TORQUE and not is_request:
            self.input_torque = od.decode_f32(data)
        elif is_request:
            if self.fault_active(now) == "no_reply":
                return []
            f = self.message(cmd, now)
            return [f] if f is not None else []
        return []

    def _timers(self, now: float) -> list[Frame]:
        out: list[Frame] = []
        t = self.c.sim.timeout_s
        if self.state == od.AxisState.CLOSED_LOOP_CONTROL and t > 0 and now - self.last_feed > t:
            self._disarm(self.bits["watchdog"])
        silent = self.fault_active(now) == "no_reply"
        if now >= self.next_hb:
            self.next_hb = now + self.c.sim.heartbeat_period_s
            if not silent:
                for cmd in (od.Cmd.HEARTBEAT, od.Cmd.GET_TEMPERATURE, od.Cmd.GET_TORQUES):
                    f = self.message(cmd, now)
                    if f is not None:
                        out.append(f)
        if self.c.sim.encoder_period_s > 0 and now >= self.next_enc:
            self.next_enc = max(self.next_enc + self.c.sim.encoder_period_s, now)
            if not silent:
                out.append(self.message(od.Cmd.GET_ENCODER_ESTIMATES, now))
        return out
