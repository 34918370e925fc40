"""The simulated MIT drive's frame handling (CAN.md §1.11): what it answers, its registers
(Damiao's 0x7FF service), its latched faults and its own watchdog. Pure frame logic over the
plant its host class integrates (`sim.drives.host`)."""

from __future__ import annotations

import can

from common.config import Config
from common.motors.frame import Frame
from common.motors.protocols import BROADCAST
from common.motors.protocols.mit import codec as mit
from common.motors.protocols.mit.keys import mit_profile, mit_reply_id

class MitDrive:
    """An MIT-protocol drive: one reply per frame addressed to it (§1.11). A mixin over the
    simulated drive's host class (`sim.drives.host.SimCanMotor`: the plant, `drive_state()`,
    `fault_active()`, `started()`), which calls `_handle` and `_timers` and integrates its rotor
    under `law()`."""

    def __init__(self, cfg: Config, bus: can.BusABC | None = None) -> None:
        super().__init__(cfg, bus)  # type: ignore[call-arg]
        # registers at start: the profile's (factory), or what the config needs (set up)
        factory = self.c.sim.registers == "factory"
        self.prof = mit.PROFILES[self.c.profile] if factory else mit_profile(self.c)
        self.id = self.c.motor_id
        self.cmd_id = self.prof.cmd_id(self.id)
        self.reply_id = self.prof.reply_id(self.id) if factory else mit_reply_id(self.c, self.prof)
        self.dlc = self.c.sim.reply_dlc or self.prof.reply_dlc
        self.enabled = False
        self.cmd = mit.MitCommand()
        self.last_cmd = 0.0
        self.latched = 0                 # Damiao fault status / CubeMars error, until cleared
        self.p_zero = 0.0                # rad, set by FE while disabled
        lim = self.prof.limits
        # what the drive stores (survives a power cycle) and what it runs on (RAM: writes land
        # here; the save operation 0xAA copies it to flash; a power cycle reloads it from flash)
        self.flash: dict[int, float | int] = {
            mit.DM_RID_MST_ID: self.reply_id, mit.DM_RID_ESC_ID: self.id,
            mit.DM_RID_TIMEOUT: round(self.c.sim.timeout_s / 50e-6),
            mit.DM_RID_CTRL_MODE: mit.DM_MODE_MIT,
            mit.DM_RID_PMAX: lim.p_max, mit.DM_RID_VMAX: lim.v_max, mit.DM_RID_TMAX: lim.t_max}
        self.registers: dict[int, float | int] = dict(self.flash)
        self.saves = 0

    def power_cycle(self) -> None:
        """The supply cut and back (a hardware e-stop): disabled, faults cleared, RAM lost,
        every register (ids, ranges, timeout) as last saved to flash."""
        self.enabled, self.latched, self.cmd = False, 0, mit.MitCommand()
        self.registers = dict(self.flash)
        self.id = int(self.flash[mit.DM_RID_ESC_ID])
        self.cmd_id = self.prof.cmd_id(self.id)
        self.reply_id = int(self.flash[mit.DM_RID_MST_ID])
        self._set_register(mit.DM_RID_PMAX, self.flash[mit.DM_RID_PMAX])

    def is_enabled(self) -> bool:
        return self.enabled

    @property
    def address(self) -> int:
        """What tells this drive's frames from the others' on a shared bus: its command id."""
        return self.cmd_id

    @staticmethod
    def route(msg: can.Message) -> int | None:
        """The address `msg` is for; `BROADCAST` for every drive (Damiao's 0x7FF service
        frames, each drive takes its own), None for no drive."""
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return None
        return BROADCAST if msg.arbitration_id == mit.DM_SERVICE_ID else msg.arbitration_id

    def _set_register(self, rid: int, value: float | int) -> None:
        """A register write: the ranges are what the drive packs and unpacks with, MST_ID is
        where it replies, CTRL_MODE other than MIT makes it ignore MIT frames."""
        self.registers[rid] = value
        if rid in (mit.DM_RID_PMAX, mit.DM_RID_VMAX, mit.DM_RID_TMAX) and value > 0:
            self.prof = self.prof.with_limits(p_max=self.registers[mit.DM_RID_PMAX],
                                              v_max=self.registers[mit.DM_RID_VMAX],
                                              t_max=self.registers[mit.DM_RID_TMAX])

    def mit_mode(self) -> bool:
        return self.prof.vendor != "damiao" or \
            self.registers[mit.DM_RID_CTRL_MODE] == mit.DM_MODE_MIT

    def timeout_s(self) -> float:
        if self.prof.vendor == "damiao":
            return self.registers[mit.DM_RID_TIMEOUT] * 50e-6
        return self.c.sim.timeout_s

    def law(self) -> tuple | None:
        """τ = kp (p − (p_meas − p_zero)) + kd (v − v_meas) + t within ±T_MAX while enabled."""
        if not self.enabled:
            return None
        c = self.cmd
        return (c.p, c.v, c.kp, c.kd, c.t, self.prof.limits.t_max, self.p_zero)

    def _fault_codes(self, now: float) -> tuple[int, float]:
        """(latched code or 0, temperature) after applying an active fault."""
        f = self.fault_active(now)
        temp = self.c.sim.temperature_c
        dm = self.prof.vendor == "damiao"
        if f == "error" and not self.latched:
            self.latched = 0xA if dm else 2                   # over-current
            self.enabled = False
        elif f == "over_temperature":
            temp = self.c.sim.fault_temperature_c
            if not self.latched:
                self.latched = mit.DM_OVER_TEMPERATURE[0] if dm else mit.CUBEMARS_OVER_TEMPERATURE
                self.enabled = False
        return self.latched, temp

    def reply(self, now: float) -> Frame:
        code, temp = self._fault_codes(now)
        # the drive's position wraps within its field's ±P_MAX
        p, v, tau = self.rotor.reply_state(self.p_zero, self.prof.limits.p_max, self.law())
        if self.prof.vendor == "damiao":
            status = code or (mit.DM_ENABLED if self.enabled else mit.DM_DISABLED)
            data = mit.pack_reply(self.prof, self.id, p, v, tau, status=status,
                                  temperature_c=temp, temperature2_c=temp - 2, dlc=self.dlc)
        else:
            data = mit.pack_reply(self.prof, self.id, p, v, tau, temperature_c=temp,
                                  error=code if self.prof.tail == "temp_err" else 0, dlc=self.dlc)
        return Frame(self.reply_id, data)

    def _handle(self, msg: can.Message, now: float) -> list[Frame]:
        if msg.is_remote_frame or msg.is_extended_id:
            return []
        data = bytes(msg.data)
        if msg.arbitration_id == mit.DM_SERVICE_ID and self.prof.vendor == "damiao":
            return self._service(data, now)
        if msg.arbitration_id != self.cmd_id or len(data) != 8:
            return []                   # not for us (also our own replies on udp_multicast)
        self.received += 1
        if not self.mit_mode():
            return []                   # "fails silently with no movement or feedback" (§1.8.2)
        kind = mit.special_kind(data)
        if kind == "enable":
            if not self.latched:
                self.enabled = True
                self.enabled_at = now
                self.last_cmd = now
                self.started()
        elif kind == "disable":
            self.enabled = False
            self.cmd = mit.MitCommand()
        elif kind == "zero":
            if not self.enabled:
                self.p_zero = self.drive_state()[0]
        elif kind == "clear":
            if self.prof.vendor == "damiao":
                self.latched = 0
        else:
            self.last_cmd = now
            if self.enabled:
                self.cmd = mit.unpack_command(self.prof.limits, data)
        if self.fault_active(now) == "no_reply":
            return []
        return [self.reply(now)]

    def _service(self, data: bytes, now: float) -> list[Frame]:
        svc = mit.dm_parse_service(data)
        if svc is None or svc[0] != self.id:
            return []
        _, op, rid, raw = svc
        if self.fault_active(now) == "no_reply":
            return []
        if op == mit.DM_OP_REFRESH:
            return [self.reply(now)]
        if op == mit.DM_OP_SAVE:
            if not self.enabled:                        # Damiao saves only while disabled
                self.flash = dict(self.registers)
                self.saves += 1
            return []
        if op == mit.DM_OP_WRITE and rid in self.registers and not self.enabled:
            self._set_register(rid, mit.dm_decode_register_value(rid, raw))
        if op in (mit.DM_OP_READ, mit.DM_OP_WRITE) and rid in self.registers:
            value = mit.dm_register_value(rid, self.registers[rid])
            out = [Frame(self.reply_id, bytes((self.id & 0xFF, self.id >> 8, op, rid)) + value)]
            self.reply_id = int(self.registers[mit.DM_RID_MST_ID])
            return out
        return []

    def _timers(self, now: float) -> list[Frame]:
        t = self.timeout_s()
        if self.enabled and t > 0 and now - self.last_cmd > t:
            if self.prof.vendor == "damiao":
                self.enabled = False                  # disables and latches 0xD
                self.latched = mit.DM_TIMEOUT
            else:
                self.cmd = mit.MitCommand()           # Katz-like: zero commands
        return []
