"""An ODrive axis over CANSimple in torque control, over python-can: `OdriveMotor`.

The shared bus thread, limits, watchdog and safe stop are `common.motors.driver.CanMotor`'s;
this is the protocol's part: the bring-up (Clear_Errors, Set_Controller_Mode, a heartbeat, then
closed loop), Set_Input_Torque, the cyclic (or polled) encoder estimates and the heartbeat's
axis errors.
"""

from __future__ import annotations

import math
from collections import deque

import can

from common.config import Config
from common.errors import ActuatorError
from common.motors.driver import NS, TWO_PI, CanMotor, to_message
from common.motors.frame import Frame
from common.motors.protocols.odrive import codec as od


class OdriveMotor(CanMotor):
    """An ODrive axis over CANSimple in torque control."""
    kind = "odrive"

    def __init__(self, cfg: Config, role: str, bus: can.BusABC | None = None) -> None:
        c = cfg.can
        self.node = c.node_id
        self.version = c.odrive_firmware
        self.heartbeat: od.Heartbeat | None = None
        self._hb_count = 0
        self._last_enc_ns = 0
        self._torque_est = math.nan
        self._armed = False                 # closed loop seen since enable()
        self._pending: deque[int] = deque(maxlen=1024)   # polled encoder requests (cycle time)
        self._f_idle = od.set_axis_state(c.node_id, od.AxisState.IDLE)
        self._f_zero = od.set_input_torque(c.node_id, 0.0)
        self._f_poll = od.request(c.node_id, od.Cmd.GET_ENCODER_ESTIMATES)
        self._m_poll = to_message(self._f_poll)
        self._torque_id = od.arb_id(c.node_id, od.Cmd.SET_INPUT_TORQUE)
        super().__init__(cfg, role, bus)

    def _label(self) -> str:
        return (f"motor {self.role!r} (odrive node {self.c.node_id} on "
                f"{self.c.interface}:{self.c.channel})")

    def _torque_messages(self, t_nm: float) -> list[can.Message]:
        # od.set_input_torque's payload straight into the message (no Frame a tick); the poll
        # request is one message sent each tick (a send does not change it)
        m = can.Message(arbitration_id=self._torque_id, data=od.input_torque_data(t_nm),
                        is_extended_id=False)
        return [m, self._m_poll] if self.c.odrive_poll_encoder else [m]

    def _disable_frames(self) -> list[Frame]:
        return [self._f_zero, self._f_idle]

    def _note_request(self, now_ns: int) -> None:
        if self.c.odrive_poll_encoder:
            self._pending.append(now_ns)

    def _enable_sequence(self) -> None:
        n = self.node
        with self._send_lock:
            for f in (od.clear_errors(n, self.version),
                      od.set_controller_mode(n, od.ControlMode.TORQUE_CONTROL,
                                             od.InputMode.PASSTHROUGH),
                      self._f_zero, od.request(n, od.Cmd.HEARTBEAT)):
                self._send(f)
        self._armed = False
        hb0 = self._hb_count
        self._wait(lambda: self._hb_count > hb0, "a heartbeat request")
        with self._send_lock:
            self._enabled = True
            self._send(od.set_axis_state(n, od.AxisState.CLOSED_LOOP_CONTROL))
            self._send(od.request(n, od.Cmd.HEARTBEAT))
            self._send(self._f_poll)
        try:
            hb1 = self._hb_count
            self._wait(lambda: self._hb_count > hb1 and self.heartbeat is not None
                       and self.heartbeat.axis_state == od.AxisState.CLOSED_LOOP_CONTROL
                       and self._last_enc_ns > 0, "closed-loop control (Set_Axis_State 8)")
            self._armed = True
        except ActuatorError:
            self._enabled = False
            raise

    def _on_frame(self, msg: can.Message, now_ns: int) -> None:
        node, cmd = od.split_id(msg.arbitration_id)
        if node != self.node or msg.is_extended_id or msg.is_remote_frame or len(msg.data) < 8:
            self.counters["foreign"] += 1    # includes our own echoed requests and commands
            return
        data = bytes(msg.data)
        if cmd == od.Cmd.GET_ENCODER_ESTIMATES:
            pos, vel = od.decode_encoder_estimates(data)
            self._last_enc_ns = now_ns
            with self._state_lock:
                stale = now_ns - self.c.reply_timeout_s * NS      # requests that got no answer
                while self._pending and self._pending[0] < stale:
                    self._pending.popleft()
                if self._pending:
                    self.cycle.add_ns(now_ns - self._pending.popleft())
            self._update(pos * TWO_PI, vel * TWO_PI, self._torque_est, now_ns, None)
        elif cmd == od.Cmd.HEARTBEAT:
            hb = od.decode_heartbeat(data, self.version)
            with self._cond:
                self.heartbeat = hb
                self._hb_count += 1
                enabled = self._enabled
                self._cond.notify_all()
            if enabled and hb.axis_error:
                self._trip(f"{self.label}: axis error 0x{hb.axis_error:08X} "
                           f"({od.error_names(hb.axis_error, self.version)}), state "
                           f"{_state_name(hb.axis_state)}")
            elif enabled and self._armed and hb.axis_state != od.AxisState.CLOSED_LOOP_CONTROL:
                self._trip(f"{self.label}: axis left closed-loop control (state "
                           f"{_state_name(hb.axis_state)}): disabled from elsewhere (`teleop can "
                           f"disable`, another host) or reset")
        elif cmd == od.Cmd.GET_TEMPERATURE and self.version == "0.6":
            fet, motor = od.decode_temperature(data)
            t = max(fet, motor)
            with self._cond:
                self.temperature_c = t
            if t > self.c.max_temperature_c:
                self._trip(f"{self.label}: temperature {t:.0f} °C above max_temperature_c "
                           f"{self.c.max_temperature_c:g} °C")
        elif cmd == od.Cmd.GET_TORQUES and self.version == "0.6":
            self._torque_est = od.decode_torques(data)[1]
        elif cmd == od.Cmd.GET_ERROR and self.version == "0.6":
            active, _ = od.decode_error(data)
            if active and self._enabled:
                self._trip(f"{self.label}: active errors 0x{active:08X} "
                           f"({od.error_names(active)})")
        else:
            self.counters["foreign"] += 1

    def _check_replies(self, now_ns: int) -> None:
        last = self._last_enc_ns
        if not last:
            return
        n = int((now_ns - last) / (self.c.reply_timeout_s * NS))
        with self._state_lock:
            if n > self._consec_missed:
                self.counters["missed"] += n - self._consec_missed
                self._consec_missed = n
        if n > self.c.max_missed_replies:
            self._trip(f"{self.label}: no encoder estimate for {(now_ns - last) / NS:.3f} s "
                       f"({n} × reply_timeout_s {self.c.reply_timeout_s:g} > "
                       f"max_missed_replies {self.c.max_missed_replies})")


def _state_name(state: int) -> str:
    try:
        return f"{state} {od.AxisState(state).name}"
    except ValueError:
        return str(state)


def make_actuator(cfg: Config, role: str) -> OdriveMotor:
    return OdriveMotor(cfg, role)
