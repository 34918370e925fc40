"""An MIT mini-cheetah drive (Damiao, CubeMars AK, Katz, MyActuator) over python-can: `MitMotor`.

The shared bus thread, limits, watchdog and safe stop are `common.motors.driver.CanMotor`'s;
this is the protocol's part: the enable sequence (disable, clear a latched timeout, Damiao's
TIMEOUT register, the all-zero command, enable), one reply per command, and the reply's faults.
"""

from __future__ import annotations

import logging
import time
from collections import deque

import can

from common.config import Config
from common.errors import ActuatorError
from common.motors.driver import NS, CanMotor
from common.motors.frame import Frame
from common.motors.protocols.mit import codec as mit
from common.motors.protocols.mit.keys import mit_profile, mit_reply_id

log = logging.getLogger("teleop.can")


class MitMotor(CanMotor):
    """A motor speaking the MIT mini-cheetah protocol (Damiao, CubeMars AK, Katz, MyActuator)."""
    kind = "mit"
    replies_answer_commands = True

    def __init__(self, cfg: Config, role: str, bus: can.BusABC | None = None) -> None:
        self.prof = mit_profile(cfg.can)
        self.reply_id = mit_reply_id(cfg.can, self.prof)
        self.cmd_id = self.prof.cmd_id(cfg.can.motor_id)
        self._pending: deque[int] = deque(maxlen=1024)
        self._rx = mit.receiver(self.prof, cfg.can.motor_id, self.reply_id, cfg.can.unwrap_position)
        self.last_reply: mit.MitFeedback | None = None
        self._reg_pending = False
        self._t_residual = 0.0               # can.torque_rounding = dither: carried error (N·m)
        mid = cfg.can.motor_id
        self._f_disable = mit.special_frame(self.prof, mid, mit.DISABLE)
        self._f_enable = mit.special_frame(self.prof, mid, mit.ENABLE)
        self._f_clear = mit.special_frame(self.prof, mid, mit.CLEAR_ERROR)
        self._f_limp = mit.torque_frame(self.prof, mid, 0.0)
        super().__init__(cfg, role, bus)

    def _label(self) -> str:
        return (f"motor {self.role!r} ({self.c.profile} id 0x{self.c.motor_id:02X} on "
                f"{self.c.interface}:{self.c.channel})")

    def _torque_messages(self, t_nm: float) -> list[can.Message]:
        # mit.torque_command's bytes, straight into the message (no Frame a tick)
        data, self._t_residual = self.prof.limits.codec.torque_command(
            t_nm, self.c.torque_rounding, self._t_residual)
        return [can.Message(arbitration_id=self.cmd_id, data=data, is_extended_id=False)]

    def _disable_frames(self) -> list[Frame]:
        return [self._f_limp, self._f_disable]

    def _note_request(self, now_ns: int) -> None:
        self._pending.append(now_ns)

    def _request(self, f: Frame, what: str) -> None:
        """Send a frame that gets one reply, and wait for it."""
        with self._cond:
            n = self.counters["replies"]
            self._note_request(time.perf_counter_ns())
        with self._send_lock:
            self._send(f)
        self._wait(lambda: self.counters["replies"] > n, what)

    def _enable_sequence(self) -> None:
        c = self.c
        self._request(self._f_disable, "disable (FD)")
        st = self.last_reply.status if self.last_reply else None
        if st == mit.DM_TIMEOUT:
            # a previous host stopped commanding: that latch is expected, clear it
            self._request(self._f_clear, "clear error (FB)")
            st = self.last_reply.status
        if st is not None and st not in (mit.DM_DISABLED, mit.DM_ENABLED):
            raise ActuatorError(f"{self.label}: drive in fault before enable: status 0x{st:X} "
                                f"({mit.DM_STATUS.get(st, 'unknown')}); clear it and retry")
        if self.prof.vendor == "damiao" and c.drive_timeout_ms > 0:
            ticks = round(c.drive_timeout_ms * 20)          # 50 µs ticks
            # a write to the drive is said, every time (it outlives this process in RAM)
            log.warning("%s: writing the drive's TIMEOUT register (RID 9) = %d × 50 µs "
                        "(%g ms, can.drive_timeout_ms; RAM)", self.label, ticks,
                        c.drive_timeout_ms)
            self._reg_pending = True
            self._request(mit.dm_write_register(c.motor_id, mit.DM_RID_TIMEOUT, ticks),
                          "write of the TIMEOUT register")
            self._reg_pending = False
        self._request(self._f_limp, "the all-zero command")
        with self._send_lock:
            self._enabled = True            # replies to FC are judged as an enabled drive
        try:
            self._request(self._f_enable, "enable (FC)")
        except ActuatorError:
            self._enabled = False
            raise
        if self.prof.byte0 == "status_id" and self.last_reply.status != mit.DM_ENABLED:
            self.disable()
            raise ActuatorError(f"{self.label}: drive did not enable (status "
                                f"0x{self.last_reply.status:X}); is CTRL_MODE MIT?")

    def _on_frame(self, msg: can.Message, now_ns: int) -> None:
        if msg.is_remote_frame or msg.is_extended_id:
            self.counters["foreign"] += 1
            return
        kind, fb, p, temp = self._rx.receive(msg.arbitration_id, msg.data, self._reg_pending)
        if kind != mit.RX_STATE:
            if kind == mit.RX_REGISTER:
                self._reg_pending = False
                self._on_register_reply(now_ns)
            else:
                self.counters["foreign"] += 1
            return
        with self._state_lock:
            if self._pending:
                self.cycle.add_ns(now_ns - self._pending.popleft())
            self.last_reply = fb
            enabled = self._enabled
        self._update(p, fb.v, fb.t, now_ns, temp)
        why = mit.describe_fault(self.prof, fb, enabled)
        if why and enabled:
            self._trip(f"{self.label}: {why}")

    def _on_register_reply(self, now_ns: int) -> None:
        with self._cond:
            if self._pending:
                self._pending.popleft()
            self.counters["replies"] += 1
            self._consec_missed = 0
            self._cond.notify_all()

    def _check_replies(self, now_ns: int) -> None:
        limit = self.c.reply_timeout_s * NS
        with self._state_lock:
            while self._pending and now_ns - self._pending[0] > limit:
                self._pending.popleft()
                self.counters["missed"] += 1
                self._consec_missed += 1
            n = self._consec_missed
        if n > self.c.max_missed_replies:
            self._trip(f"{self.label}: {n} replies missed in a row (max_missed_replies "
                       f"{self.c.max_missed_replies}, reply_timeout_s {self.c.reply_timeout_s:g})")



def make_actuator(cfg: Config, role: str) -> MitMotor:
    return MitMotor(cfg, role)
