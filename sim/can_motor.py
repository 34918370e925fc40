"""Simulated CAN motors that answer exactly like the real drives (same frames, ids and replies).

`SimMitMotor` (CAN.md §1.11) and `SimOdrive` (§2.8) listen on a python-can bus in a thread, decode
what they receive with the same pure codecs the drivers use, drive the plant of `sim/batch/models.py`
and answer after `can.sim_reply_latency_s`. They keep their own watchdog (`can.sim_timeout_s`),
and faults can be injected (`can.sim_fault`, or `inject()` at run time): no reply, drive error
flags, over-temperature, bus error frames.

The plant is the paper's (1), in controller units, seen through the same scale factors the
driver uses (`common.motors.driver.to_drive`), so a CAN pair behaves like the in-process
simulator. Optionally the env wall acts on it (`can.sim_wall`, a slave's drive), and/or the
operator model of Table I (`can.sim_operator`, a master's drive). The operator's profile clock
starts at the drive's first enable (MIT FC, ODrive closed loop): the drive cannot see the
runtime's experiment clock, and the runtime enables its motor just before it starts waiting for
the other side, so the profile runs ahead of the runtime's `t_s` by the (short) wait for the peer;
Table I is at rest until 4 s, so this only shifts the run, it does not change it.

`trace()` (the process's --trace FILE.mcap) records the drive's true state and external force on
channel ``/drive/truth`` (`TRUTH_FIELDS`) at every frame addressed to it, stamped with
CLOCK_MONOTONIC: the ground truth for the metrics of a CAN-driven run, whose own tick log has
x_true = nan (`sim.logs.metrics.pair_metrics(..., truth=...)`).

As a process (for a pair of teleoperation processes over udp_multicast):
    python -m sim.can_motor --interface udp_multicast --channel 239.74.163.2 \
        --protocol mit --profile dm-j4310 --motor-id 1 --duration-s 60
It prints one line ``ready`` when it listens, and ends by itself after --duration-s.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import threading
import time
from typing import Any

import can

from common.config import Config, load_config
from common.errors import TeleopError
from common.runtime.signals import StopFlag, install_signal_handlers
from common.motors import mit, odrive as od
from common.motors.driver import bus_thread_priority, mit_profile, mit_reply_id, open_bus, to_controller, to_drive, \
    to_message
from common.motors.frame import Frame

from sim.batch.models import (PlantParams, integrate, measure_params, operator_force, operator_params,
                        operator_target, plant_params, quantize, wall_force, wall_params)

def sim_plant(cfg: Config) -> PlantParams:
    """The drive's plant in controller units: plant.* (the paper's units), or, with
    `can.sim_inertia_kg_m2` > 0, the SI inertia and friction at the shaft seen through the
    driver's scale factors (torque_nm = u · torque_nm_per_unit, rad = deg / position_deg_per_rad):
    M = J / (k_t · k_p), B = b / (k_t · k_p), F_c = c / k_t."""
    c = cfg.can
    if c.sim_inertia_kg_m2 <= 0:
        return plant_params(cfg)
    kt, kp = c.torque_nm_per_unit, c.position_deg_per_rad
    return PlantParams(c.sim_inertia_kg_m2 / (kt * kp), c.sim_damping_nm_s_rad / (kt * kp), 1.0,
                       c.sim_coulomb_nm / kt)


FAULTS = ("none", "no_reply", "error", "over_temperature", "bus_error")
ERROR_FRAME_ID = 0x20000004     # linux can/error.h: CAN_ERR_CRTL (controller problems)
TRUTH_TOPIC = "/drive/truth"
TRUTH_FIELDS = {"x": "number", "v": "number", "f_ext": "number", "u": "number", "x_h": "number",
                "t_op_s": "number", "enabled": "integer"}


class _Served:
    """`start()` runs `self.run` in a daemon thread; `_join()` asks it to end and waits."""
    _thread_name = "sim-can"
    _thread: threading.Thread | None = None
    _stop: threading.Event

    def start(self) -> Any:
        self._thread = threading.Thread(target=self.run, name=self._thread_name, daemon=True)
        self._thread.start()
        return self

    def _join(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def run(self, duration_s: float | None = None) -> None:
        raise NotImplementedError


class SimCanMotor(_Served):
    """The plant, the reply timing and the fault switch the two drive kinds share."""
    _thread_name = "sim-can-motor"

    def __init__(self, cfg: Config, bus: can.BusABC | None = None) -> None:
        self.cfg = cfg
        self.c = cfg.can
        self._own_bus = bus is None
        self.bus = open_bus(self.c) if bus is None else bus
        self.plant = sim_plant(cfg)
        self.wall = wall_params(cfg) if self.c.sim_wall else None
        self.op = operator_params(cfg) if self.c.sim_operator else None
        self.op_t0: float | None = None      # sim_t of the first enable: the profile's t = 0
        self.x = 0.0          # controller units: deg, deg/s
        self.v = 0.0
        # the drive's own sensing (measurement.preset): its encoder's counts and the firmware's
        # filtered difference; the reply's fields and age come from the codec and the bus
        mp = measure_params(cfg)
        self.encoder = mp if mp.quantized else None
        self.enc_w = 2.0 * math.pi * cfg.measurement.velocity_cutoff_hz
        self.enc_x = 0.0
        self.enc_v = 0.0
        self.t_last = time.perf_counter()
        self.sim_t = 0.0
        self.fault = self.c.sim_fault
        self.fault_after_s = self.c.sim_fault_after_s
        self.enabled_at: float | None = None
        self.received = 0
        self.replies = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sink: Any = None
        self._truth_ch = 0
        self._held: list | None = None      # trace(buffered=True): records until stop()

    # -- life cycle --------------------------------------------------------------------------

    def stop(self) -> None:
        self._join()
        if self._own_bus:
            self.bus.shutdown()
        if self._sink is not None:
            for t_ns, rec in self._held or ():
                self._sink.put(self._truth_ch, t_ns, rec)
            self._sink.close()

    def trace(self, path: str, buffered: bool = False) -> None:
        """Record the true state to an MCAP file at `path` (before start()). `buffered`: keep
        the records in memory and write the file at stop() (a drive in a side's process: a
        chunk written meanwhile would hold the side's interpreter for milliseconds)."""
        from common.log.mcaplog import McapSink
        # written from the bus thread itself (no writer thread: a normal-priority thread holding
        # the GIL would delay a SCHED_FIFO bus thread); ~10 µs a record, a chunk every ~2 s
        self._sink = McapSink(path, threaded=False, metadata={"drive": {
            "kind": type(self).__name__, "wall": str(self.wall is not None),
            "operator": str(self.op is not None)}})
        self._truth_ch = self._sink.channel(TRUTH_TOPIC, "teleop.DriveTruth", TRUTH_FIELDS)
        self._held = [] if buffered else None

    def __enter__(self) -> "SimCanMotor":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def inject(self, fault: str, after_s: float = 0.0) -> None:
        """Switch a fault on (or "none" off), `after_s` after enable (0: now)."""
        if fault not in FAULTS:
            raise ValueError(f"fault {fault!r} is not one of {', '.join(FAULTS)}")
        with self._lock:
            self.fault = fault
            self.fault_after_s = after_s

    def run(self, duration_s: float | None = None) -> None:
        bus_thread_priority(self.c.sim_rt_priority, "simulated drive")
        deadline = None if duration_s is None else time.perf_counter() + duration_s
        poll = self.c.io_poll_s
        while not self._stop.is_set() and (deadline is None or time.perf_counter() < deadline):
            try:
                msg = self.bus.recv(timeout=min(poll, self._next_event_s()))
            except (can.CanError, OSError, ValueError):
                if self._stop.is_set():
                    break
                time.sleep(poll)
                continue
            self.step(msg, time.perf_counter())

    def step(self, msg: can.Message | None, now: float) -> None:
        """One received frame (or None: only the timers) at `now` (perf_counter s): integrate
        the plant up to now, answer, run the timers, record the truth."""
        replies, cyclic = self.exchange(msg, now)
        if replies:
            self._send(replies, delay=True)
        if cyclic:
            self._send(cyclic, delay=False)

    def exchange(self, msg: can.Message | None, now: float) -> tuple[list[Frame], list[Frame]]:
        """`step` without the sending: (replies, cyclic frames) for a host that sends them."""
        with self._lock:
            self._advance(now)
            seen = self.received
            replies = self._handle(msg, now) if msg is not None and \
                not msg.is_error_frame else []
            cyclic = self._timers(now)
            if self._sink is not None and self.received != seen:
                if self._held is not None:
                    self._held.append((time.monotonic_ns(), self.truth(now)))
                else:
                    self._sink.put(self._truth_ch, time.monotonic_ns(), self.truth(now))
        return replies, cyclic

    def answer(self, msg: can.Message | None, now: float) -> list[can.Message]:
        """`exchange` as the messages a bus hands back at once (the drive in its host's thread,
        `sim.sim_bus`): the replies, the cyclic frames, and an error frame while a bus_error
        fault is on."""
        replies, cyclic = self.exchange(msg, now)
        out = [to_message(f) for f in (*replies, *cyclic)]
        self.replies += len(out)
        if (err := self.error_frame(now)) is not None:
            out.append(err)
        return out

    # -- shared parts ------------------------------------------------------------------------

    def _next_event_s(self) -> float:
        return self.c.io_poll_s

    def fault_active(self, now: float) -> str:
        """The injected fault in force now: `fault_after_s` counts from the last enable."""
        if self.fault == "none" or self.fault_after_s <= 0:
            return self.fault
        if self.enabled_at is None:
            return "none"
        return self.fault if now - self.enabled_at >= self.fault_after_s else "none"

    def _send(self, frames: list[Frame], delay: bool) -> None:
        lat = self.c.sim_reply_latency_s
        if delay and lat > 0:
            time.sleep(lat)
        for f in frames:
            try:
                self.bus.send(to_message(f), timeout=self.c.send_timeout_s)
                self.replies += 1
            except (can.CanError, OSError, ValueError):
                pass
        if (err := self.error_frame(time.perf_counter())) is not None:
            try:
                self.bus.send(err)
            except (can.CanError, OSError, ValueError):
                pass

    def error_frame(self, now: float) -> can.Message | None:
        """The error frame the bus carries while a bus_error fault is on, else None."""
        if self.fault_active(now) != "bus_error":
            return None
        return can.Message(arbitration_id=ERROR_FRAME_ID, is_error_frame=True,
                           is_extended_id=True, data=bytes(8))

    def torque_units(self, now: float) -> float:
        """Force units the drive applies now (subclasses)."""
        return 0.0

    def op_time(self, sim_t: float) -> float:
        """The operator profile's time at plant time `sim_t` (0 until the first enable)."""
        return 0.0 if self.op_t0 is None else sim_t - self.op_t0

    def env_force(self, x: float, v: float, sim_t: float) -> float:
        """External force on the plant (force units): the wall and/or the operator, or none."""
        f = 0.0
        if self.wall is not None:
            f += wall_force(self.wall, x, v)
        if self.op is not None:
            f += operator_force(self.op, x, v, self.op_time(sim_t))
        return float(f)

    def started(self) -> None:
        """Called (under the lock) when the drive enables: the first one starts the operator."""
        if self.op_t0 is None:
            self.op_t0 = self.sim_t

    def is_enabled(self) -> bool:
        return False

    def truth(self, now: float) -> dict[str, float]:
        t_op = self.op_time(self.sim_t)
        x_h = operator_target(self.op, t_op)[1] if self.op is not None else math.nan
        return {"x": self.x, "v": self.v, "f_ext": self.env_force(self.x, self.v, self.sim_t),
                "u": self.torque_units(now), "x_h": float(x_h), "t_op_s": t_op,
                "enabled": int(self.is_enabled())}

    def _advance(self, now: float) -> None:
        """Integrate the plant from the last call to now, the drive's torque law per step."""
        dt_total = min(now - self.t_last, 0.05)     # a stalled thread must not blow up the plant
        self.t_last = now
        if dt_total <= 0:
            return
        h = self.cfg.sim.dt_s
        n = max(1, math.ceil(dt_total / h))
        h = dt_total / n
        force = self.env_force
        for _ in range(n):
            u = self.torque_units(now)
            self.x, self.v = integrate(self.plant, self.x, self.v, u, force, self.sim_t, h,
                                       self.cfg.sim.substeps, self.cfg.sim.integrator)
            self.sim_t += h
            if self.encoder is not None:
                q = float(quantize(self.encoder, self.x))
                a = 1.0 - math.exp(-self.enc_w * h)
                self.enc_v += a * ((q - self.enc_x) / h - self.enc_v)
                self.enc_x = q

    def drive_state(self) -> tuple[float, float]:
        """(p rad, v rad/s) the drive's encoder reads."""
        if self.encoder is not None:
            p, v, _ = to_drive(self.c, self.enc_x, self.enc_v, 0.0)
            return p, v
        p, v, _ = to_drive(self.c, self.x, self.v, 0.0)
        return p, v

    def _handle(self, msg: can.Message, now: float) -> list[Frame]:
        raise NotImplementedError

    def _timers(self, now: float) -> list[Frame]:
        return []


class SimMitMotor(SimCanMotor):
    """An MIT-protocol drive: one reply per frame addressed to it (§1.11)."""

    def __init__(self, cfg: Config, bus: can.BusABC | None = None) -> None:
        super().__init__(cfg, bus)
        self.prof = mit_profile(self.c)
        self.id = self.c.motor_id
        self.cmd_id = self.prof.cmd_id(self.id)
        self.reply_id = mit_reply_id(self.c, self.prof)
        self.dlc = self.c.sim_reply_dlc or self.prof.reply_dlc
        self.enabled = False
        self.cmd = mit.MitCommand()
        self.last_cmd = 0.0
        self.latched = 0                 # Damiao fault status / CubeMars error, until cleared
        self.p_zero = 0.0                # rad, set by FE while disabled
        lim = self.prof.limits
        self.registers: dict[int, float | int] = {
            mit.DM_RID_MST_ID: self.reply_id, mit.DM_RID_ESC_ID: self.id,
            mit.DM_RID_TIMEOUT: round(self.c.sim_timeout_s / 50e-6),
            mit.DM_RID_CTRL_MODE: mit.DM_MODE_MIT,
            mit.DM_RID_PMAX: lim.p_max, mit.DM_RID_VMAX: lim.v_max, mit.DM_RID_TMAX: lim.t_max}

    def is_enabled(self) -> bool:
        return self.enabled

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
        return self.c.sim_timeout_s

    def tau_nm(self) -> float:
        if not self.enabled:
            return 0.0
        p, v = self.drive_state()
        c = self.cmd
        tau = c.kp * (c.p - (p - self.p_zero)) + c.kd * (c.v - v) + c.t
        lim = self.prof.limits.t_max
        return max(-lim, min(lim, tau))

    def torque_units(self, now: float) -> float:
        return to_controller(self.c, 0.0, 0.0, self.tau_nm())[2]

    def _fault_codes(self, now: float) -> tuple[int, float]:
        """(latched code or 0, temperature) after applying an active fault."""
        f = self.fault_active(now)
        temp = self.c.sim_temperature_c
        dm = self.prof.vendor == "damiao"
        if f == "error" and not self.latched:
            self.latched = 0xA if dm else 2                   # over-current
            self.enabled = False
        elif f == "over_temperature":
            temp = self.c.sim_fault_temperature_c
            if not self.latched:
                self.latched = mit.DM_OVER_TEMPERATURE[0] if dm else mit.CUBEMARS_OVER_TEMPERATURE
                self.enabled = False
        return self.latched, temp

    def reply(self, now: float) -> Frame:
        code, temp = self._fault_codes(now)
        p, v = self.drive_state()
        p -= self.p_zero
        half = self.prof.limits.p_max
        p = (p + half) % (2 * half) - half                   # the drive's position wraps
        tau = self.tau_nm()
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


class SimOdrive(SimCanMotor):
    """An ODrive axis on CANSimple (§2.8): cyclic heartbeat/encoder, RTR answers, watchdog."""

    def __init__(self, cfg: Config, bus: can.BusABC | None = None) -> None:
        super().__init__(cfg, bus)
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
        self.t_max = self.c.t_max_nm or mit_profile(self.c).limits.t_max
        now = time.perf_counter()
        self.next_hb = now
        self.next_enc = now

    def is_enabled(self) -> bool:
        return self.state == od.AxisState.CLOSED_LOOP_CONTROL

    def _next_event_s(self) -> float:
        now = time.perf_counter()
        nxt = min(self.next_hb, self.next_enc if self.c.sim_encoder_period_s > 0 else math.inf)
        return max(0.0, nxt - now)

    def tau_nm(self) -> float:
        if self.state != od.AxisState.CLOSED_LOOP_CONTROL or \
                self.control_mode != od.ControlMode.TORQUE_CONTROL:
            return 0.0
        return max(-self.t_max, min(self.t_max, self.input_torque))

    def torque_units(self, now: float) -> float:
        return to_controller(self.c, 0.0, 0.0, self.tau_nm())[2]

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
            return self.c.sim_fault_temperature_c
        return self.c.sim_temperature_c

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
        host_cmds = (od.Cmd.ESTOP, od.Cmd.SET_AXIS_STATE, od.Cmd.SET_CONTROLLER_MODE,
                     od.Cmd.SET_INPUT_POS, od.Cmd.SET_INPUT_VEL, od.Cmd.SET_INPUT_TORQUE,
                     od.Cmd.SET_LIMITS, od.Cmd.CLEAR_ERRORS, od.Cmd.REBOOT)
        if not is_request and cmd not in host_cmds:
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
        t = self.c.sim_timeout_s
        if self.state == od.AxisState.CLOSED_LOOP_CONTROL and t > 0 and now - self.last_feed > t:
            self._disarm(self.bits["watchdog"])
        silent = self.fault_active(now) == "no_reply"
        if now >= self.next_hb:
            self.next_hb = now + self.c.sim_heartbeat_period_s
            if not silent:
                for cmd in (od.Cmd.HEARTBEAT, od.Cmd.GET_TEMPERATURE, od.Cmd.GET_TORQUES):
                    f = self.message(cmd, now)
                    if f is not None:
                        out.append(f)
        if self.c.sim_encoder_period_s > 0 and now >= self.next_enc:
            self.next_enc = max(self.next_enc + self.c.sim_encoder_period_s, now)
            if not silent:
                out.append(self.message(od.Cmd.GET_ENCODER_ESTIMATES, now))
        return out


SIM_MOTORS = {"mit": SimMitMotor, "odrive": SimOdrive}

HOST_MAX_FRAMES = 64        # frames one bus may hand a `DriveHost` per wake-up


class DriveHost(_Served):
    """Several simulated drives, each on its own bus, served by one thread that waits on all
    their sockets at once (`select` on the buses' file descriptors).

    The same frames and replies as one thread per drive, for a fraction of the wake-ups: the two
    sides of a pair tick together, so both commands usually arrive in one wake-up, and each
    drive's own reply comes back (udp_multicast echoes it) before the thread sleeps again. For
    buses whose python-can interface has a file descriptor (udp_multicast, socketcan)."""

    _thread_name = "sim-can-drives"

    def __init__(self, motors: list[SimCanMotor]) -> None:
        self.motors = motors
        self._fds: dict[int, SimCanMotor] = {}
        for m in motors:
            fd = m.bus.fileno()
            if fd < 0:
                raise TeleopError(f"a DriveHost needs buses with a file descriptor; "
                                  f"{m.c.interface!r} has none (use one thread per drive)")
            self._fds[fd] = m
        self._stop = threading.Event()

    def stop(self) -> None:
        self._join()
        for m in self.motors:
            m.stop()

    def run(self, duration_s: float | None = None) -> None:
        import select
        c = self.motors[0].c
        bus_thread_priority(c.sim_rt_priority, "simulated drives")
        deadline = None if duration_s is None else time.perf_counter() + duration_s
        fds = list(self._fds)
        poll = min(m.c.io_poll_s for m in self.motors)
        last = {id(m): time.perf_counter() for m in self.motors}
        while not self._stop.is_set() and (deadline is None or time.perf_counter() < deadline):
            wait = min(poll, *(m._next_event_s() for m in self.motors))
            try:
                ready, _, _ = select.select(fds, [], [], wait)
            except (OSError, ValueError):
                if self._stop.is_set():
                    break
                time.sleep(poll)
                continue
            for fd in ready:
                m = self._fds[fd]
                for _ in range(HOST_MAX_FRAMES):
                    try:
                        msg = m.bus.recv(timeout=0)
                    except (can.CanError, OSError, ValueError):
                        break
                    if msg is None:
                        break
                    now = time.perf_counter()
                    m.step(msg, now)
                    last[id(m)] = now
            now = time.perf_counter()
            for m in self.motors:          # the timers of a drive that heard nothing
                if now - last[id(m)] >= m.c.io_poll_s or m._next_event_s() <= 0:
                    m.step(None, now)
                    last[id(m)] = now


class SimMitBus(_Served):
    """Any number of simulated MIT drives on one bus, served by one thread: what an arm's bus
    looks like to its host. Frames are routed by command id (Damiao service frames on 0x7FF to
    every drive, each takes its own); the replies of all frames drained in one wake-up go out
    together after one `can.sim_reply_latency_s`, as CAN FD frames when the bus is FD
    (`can.fd` of the first drive: a Damiao drive set to CAN FD answers in FD)."""

    _thread_name = "sim-can-bus"

    def __init__(self, cfgs: list[Config], bus: can.BusABC | None = None) -> None:
        if not cfgs:
            raise TeleopError("a simulated bus needs at least one drive")
        self.c = cfgs[0].can
        self._own_bus = bus is None
        self.bus = open_bus(self.c) if bus is None else bus
        self.fd = self.c.fd
        self.motors = [SimMitMotor(cfg, self.bus) for cfg in cfgs]
        self.by_cmd: dict[int, SimMitMotor] = {}
        for m in self.motors:
            if m.cmd_id in self.by_cmd:
                raise TeleopError(f"two simulated drives answer command id 0x{m.cmd_id:03X}")
            self.by_cmd[m.cmd_id] = m
        self.received = 0
        self.replies = 0
        self._stop = threading.Event()

    def __enter__(self) -> "SimMitBus":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def stop(self) -> None:
        self._join()
        for m in self.motors:
            m.stop()                    # their traces; the bus is not theirs
        if self._own_bus:
            self.bus.shutdown()

    def _route(self, msg: can.Message) -> list[SimMitMotor]:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return []
        if msg.arbitration_id == mit.DM_SERVICE_ID:
            return self.motors
        m = self.by_cmd.get(msg.arbitration_id)
        return [m] if m is not None else []

    def answer(self, msg: can.Message | None, now: float) -> list[can.Message]:
        """What the bus hands back at once for `msg` (None: every drive's timers), as `run`
        sends it (`sim.sim_bus`)."""
        out = self._frames(msg, now)
        self.replies += len(out)
        return [to_message(f, self.fd) for f in out]

    def _frames(self, msg: can.Message | None, now: float) -> list[Frame]:
        """The frames the drives answer `msg` with: its drives' replies and cyclic frames, or
        for None every drive's timers' frames."""
        if msg is None:
            return [f for m in self.motors for f in m.exchange(None, now)[1]]
        out: list[Frame] = []
        for m in self._route(msg):
            replies, cyclic = m.exchange(msg, now)
            out += replies + cyclic
            self.received += 1
        return out

    def run(self, duration_s: float | None = None) -> None:
        bus_thread_priority(self.c.sim_rt_priority, "simulated bus")
        deadline = None if duration_s is None else time.perf_counter() + duration_s
        poll = self.c.io_poll_s
        last_timers = time.perf_counter()
        while not self._stop.is_set() and (deadline is None or time.perf_counter() < deadline):
            out: list[Frame] = []
            timeout = poll
            for _ in range(HOST_MAX_FRAMES):
                try:
                    msg = self.bus.recv(timeout=timeout)
                except (can.CanError, OSError, ValueError):
                    break
                if msg is None:
                    break
                timeout = 0.0
                out += self._frames(msg, time.perf_counter())
            now = time.perf_counter()
            if now - last_timers >= poll:         # every drive's watchdog and fault timers
                last_timers = now
                out += self._frames(None, now)
            if out:
                lat = self.c.sim_reply_latency_s
                if lat > 0:
                    time.sleep(lat)
                for f in out:
                    try:
                        self.bus.send(to_message(f, self.fd), timeout=self.c.send_timeout_s)
                        self.replies += 1
                    except (can.CanError, OSError, ValueError):
                        pass


def make_sim_can_motor(protocol: str, cfg: Config, bus: can.BusABC | None = None) -> SimCanMotor:
    try:
        cls = SIM_MOTORS[protocol]
    except KeyError:
        raise TeleopError(f"simulated CAN motor protocol {protocol!r} is not one of "
                          f"{', '.join(SIM_MOTORS)}") from None
    return cls(cfg, bus)


# -- the process -----------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim.can_motor", description=__doc__.split("\n")[0])
    p.add_argument("--config", action="append", default=[],
                   help="TOML file (its [can] section is used); repeatable, later files win")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override, repeatable")
    p.add_argument("--protocol", choices=tuple(SIM_MOTORS), default="mit")
    p.add_argument("--interface")
    p.add_argument("--channel")
    p.add_argument("--bus-option", action="append", default=[], metavar="KEY=VALUE",
                   help="extra python-can Bus argument, e.g. port=43113")
    p.add_argument("--profile")
    p.add_argument("--motor-id", type=int)
    p.add_argument("--reply-id", type=int)
    p.add_argument("--node-id", type=int)
    p.add_argument("--fault", choices=FAULTS)
    p.add_argument("--fault-after-s", type=float)
    p.add_argument("--latency-s", type=float, help="reply latency (can.sim_reply_latency_s)")
    p.add_argument("--timeout-s", type=float, help="drive watchdog (can.sim_timeout_s)")
    p.add_argument("--wall", action="store_true", help="the env wall acts on the plant")
    p.add_argument("--operator", action="store_true",
                   help="the operator model pushes the plant (clock from the first enable)")
    p.add_argument("--trace", metavar="FILE.mcap",
                   help="record the true state and force on /drive/truth")
    p.add_argument("--motors", type=int, default=1,
                   help="MIT: serve this many drives on the bus, ids --motor-id, +1, … "
                        "(one thread for all)")
    p.add_argument("--fd", action="store_true", help="CAN FD frames (can.fd)")
    p.add_argument("--duration-s", type=float, default=30.0, help="end by itself after this")
    return p


def config_from_args(args: argparse.Namespace) -> Config:
    sets = list(args.set)
    pairs = [("interface", args.interface), ("channel", args.channel), ("profile", args.profile),
             ("motor_id", args.motor_id), ("reply_id", args.reply_id), ("node_id", args.node_id),
             ("sim_fault", args.fault), ("sim_fault_after_s", args.fault_after_s),
             ("sim_reply_latency_s", args.latency_s), ("sim_timeout_s", args.timeout_s)]
    for key, val in pairs:
        if val is not None:
            sets.append(f"can.{key}={val!r}" if isinstance(val, str) else f"can.{key}={val}")
    if args.bus_option:
        sets.append("can.bus_options=[" + ", ".join(repr(o) for o in args.bus_option) + "]")
    if args.wall:
        sets.append("can.sim_wall=true")
    if args.operator:
        sets.append("can.sim_operator=true")
    if args.fd:
        sets.append("can.fd=true")
    return load_config(args.config, [s.replace("'", '"') for s in sets])


STOP_POLL_S = 0.05      # the main thread checks for a stop signal this often


def stop_on_signals() -> StopFlag:
    """A stop flag SIGTERM/SIGINT set, which the main thread polls (no escalation: a drive has
    nothing to unwind but its thread)."""
    stop = StopFlag()
    install_signal_handlers(stop, escalate=False)
    return stop


def serve(stopping: StopFlag, duration_s: float) -> None:
    """Print ``ready``, then return after `duration_s` or at a stop signal."""
    print("ready", flush=True)
    end = time.monotonic() + duration_s
    while not stopping and time.monotonic() < end:
        time.sleep(min(STOP_POLL_S, max(0.0, end - time.monotonic())))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    stopping = stop_on_signals()
    try:
        cfg = config_from_args(args)
        if args.motors > 1:
            return serve_bus(args, cfg, stopping)
        motor = make_sim_can_motor(args.protocol, cfg)
        if args.trace:
            motor.trace(args.trace)
    except TeleopError as err:
        print(f"sim.can_motor: error: {err}", file=sys.stderr)
        return 2
    with motor:
        serve(stopping, args.duration_s)
    print(f"done received={motor.received} replies={motor.replies}", flush=True)
    return 0


def serve_bus(args: argparse.Namespace, cfg: Config, stopping: StopFlag) -> int:
    """--motors N: N MIT drives with consecutive ids on one bus, one `SimMitBus`."""
    if args.protocol != "mit" or args.trace:
        print("sim.can_motor: error: --motors > 1 serves MIT drives, without --trace",
              file=sys.stderr)
        return 2
    cfgs = [dataclasses.replace(cfg, can=dataclasses.replace(cfg.can,
                                                             motor_id=cfg.can.motor_id + i))
            for i in range(args.motors)]
    try:
        host = SimMitBus(cfgs)
    except TeleopError as err:
        print(f"sim.can_motor: error: {err}", file=sys.stderr)
        return 2
    with host.start():
        serve(stopping, args.duration_s)
    print(f"done received={host.received} replies={host.replies}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
