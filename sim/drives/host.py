"""Simulated CAN motors that answer exactly like the real drives (same frames, ids and replies).

`SimCanMotor` is what every simulated drive shares: it listens on a python-can bus in a thread
(or answers in the sender's, `sim.drives.teleop_sim`), drives its rotor in the control core
(`drive_rotor`: common/core/src/can_drive.rs) and answers after `can.sim.reply_latency_s`; what
it answers is its protocol's (`Protocol.drive`, a mixin in the protocol's package decoding what
it receives with the same pure codecs the drivers use; `drive_class(protocol)` puts the two
together). They keep their own watchdog (`can.sim.timeout_s`), and faults can be injected
(`can.sim.fault`, or `inject()` at run time): no reply, drive error flags, over-temperature, bus
error frames.

The plant is the paper's (1), in controller units, seen through the same scale factors the
driver uses (`common.motors.driver.to_drive`), so a CAN pair behaves like the in-process
simulator; the protocol's mixin says the drive's torque law (`law()`), which the rotor applies
at its encoder's reading each step. Optionally the env wall acts on it (`can.sim.wall`, a
slave's drive), and/or the operator model of Table I (`can.sim.operator`, a master's drive). The
operator's profile clock starts at the drive's first enable (MIT FC, ODrive closed loop): the
drive cannot see the runtime's experiment clock, and the runtime enables its motor just before
it starts waiting for the other side, so the profile runs ahead of the runtime's `t_s` by the
(short) wait for the peer; Table I is at rest until 4 s, so this only shifts the run, it does
not change it.

`trace()` (the process's --trace FILE.mcap) records the drive's true state and external force on
channel ``/drive/truth`` (`TRUTH_FIELDS`) at every frame addressed to it, stamped with
CLOCK_MONOTONIC: the ground truth for the metrics of a CAN-driven run, whose own tick log has
x_true = nan (`sim.logs.metrics.pair_metrics(..., truth=...)`).

`DriveHost` serves drives on several buses from one thread, `SimBus` several drives on one bus
(an arm's). As a process: `teleop can simulate` (`sim.drives.cli`).
"""

from __future__ import annotations

import functools
import math
import threading
import time
from typing import Any

import can

from common.config import Config
from common.control.batch import DriveRotor
from common.config.can import FAULTS
from common.errors import TeleopError
from common.motors import protocols
from common.motors.driver import bus_thread_priority, open_bus, to_controller, to_message
from common.motors.frame import Frame

from sim.batch.models import (OPERATOR_FIELDS, PLANT_FIELDS, WALL_FIELDS, PlantParams, columns,
                              measure_params, operator_params, plant_params, wall_params)

def sim_plant(cfg: Config) -> PlantParams:
    """The drive's plant in controller units: plant.* (the paper's units), or, with
    `can.sim.inertia_kg_m2` > 0, the SI inertia and friction at the shaft seen through the
    driver's scale factors (torque_nm = u · torque_nm_per_unit, rad = deg / position_deg_per_rad):
    M = J / (k_t · k_p), B = b / (k_t · k_p), F_c = c / k_t."""
    c = cfg.can
    if c.sim.inertia_kg_m2 <= 0:
        return plant_params(cfg)
    kt, kp = c.torque_nm_per_unit, c.position_deg_per_rad
    return PlantParams(c.sim.inertia_kg_m2 / (kt * kp), c.sim.damping_nm_s_rad / (kt * kp), 1.0,
                       c.sim.coulomb_nm / kt)


def drive_rotor(cfg: Config) -> Any:
    """The drive's rotor in the control core (`common/core/src/can_drive.rs`): `sim_plant`,
    the wall (`can.sim.wall`) and/or the operator (`can.sim.operator`), the integrator of
    `sim.*`, the driver's scale factors, and the encoder of `measurement.*` when it quantises."""
    c = cfg.can
    pl = sim_plant(cfg)
    wall = wall_params(cfg) if c.sim.wall else None
    op = operator_params(cfg) if c.sim.operator else None
    mp = measure_params(cfg)
    encoder = ((float(mp.resolution_deg), 2.0 * math.pi * cfg.measurement.velocity_cutoff_hz)
               if mp.quantized else None)
    return DriveRotor(
        columns(pl, PLANT_FIELDS), None if wall is None else columns(wall, WALL_FIELDS),
        None if op is None else (op.kind, (list(op.script_t), list(op.script_x)),
                                 columns(op, OPERATOR_FIELDS)),
        cfg.sim.integrator, cfg.sim.substeps, cfg.sim.dt_s,
        (float(c.direction), float(c.position_deg_per_rad), float(c.zero_offset_deg),
         float(c.torque_nm_per_unit)),
        encoder, time.perf_counter())


ERROR_FRAME_ID = 0x20000004     # linux can/error.h: CAN_ERR_CRTL (controller problems)
TRUTH_TOPIC = "/drive/truth"
TRUTH_FIELDS = {"x": "number", "v": "number", "f_ext": "number", "u": "number", "x_h": "number",
                "t_op_s": "number", "enabled": "integer"}


def truth_record(values: tuple, enabled: bool) -> dict[str, float]:
    """A `TRUTH_FIELDS` record from the rotor's truth (x, v, f_ext, u, x_h, t_op_s)."""
    x, v, f, u, x_h, t_op = values
    return {"x": x, "v": v, "f_ext": f, "u": u, "x_h": x_h, "t_op_s": t_op,
            "enabled": int(enabled)}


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
        # the plant with its wall or operator, and the drive's own sensing (measurement.preset:
        # its encoder's counts and the firmware's filtered difference); the reply's fields and
        # age come from the codec and the bus
        self.rotor = drive_rotor(cfg)
        self.wall = self.c.sim.wall
        self.op = self.c.sim.operator
        self.fault = self.c.sim.fault
        self.fault_after_s = self.c.sim.fault_after_s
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
            for t_ns, values, enabled in self._held or ():
                self._sink.put(self._truth_ch, t_ns, truth_record(values, enabled))
            self._sink.close()

    def trace(self, path: str, buffered: bool = False) -> None:
        """Record the true state to an MCAP file at `path` (before start()). `buffered`: keep
        the records in memory and write the file at stop() (a drive in a side's process: a
        chunk written meanwhile would hold the side's interpreter for milliseconds)."""
        from common.log.mcaplog import McapSink
        # written from the bus thread itself (no writer thread: a normal-priority thread holding
        # the GIL would delay a SCHED_FIFO bus thread); ~10 µs a record, a chunk every ~2 s
        self._sink = McapSink(path, threaded=False, metadata={"drive": {
            "kind": type(self).__name__, "wall": str(self.wall),
            "operator": str(self.op)}})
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
        bus_thread_priority(self.c.sim.rt_priority, "simulated drive")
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

    def exchange(self, msg: can.Message | None, now: float, timers: bool = True
                 ) -> tuple[list[Frame], list[Frame]]:
        """`step` without the sending: (replies, cyclic frames) for a host that sends them.
        `timers`: run the drive's timers too (a host that runs them on a clock of its own, as
        a teleop_sim bus does, leaves them out of each frame)."""
        with self._lock:
            self._advance(now)
            seen = self.received
            replies = self._handle(msg, now) if msg is not None and \
                not msg.is_error_frame else []
            cyclic = self._timers(now) if timers else []
            if self._sink is not None and self.received != seen:
                if self._held is not None:        # plain values now, the record at stop()
                    self._held.append((time.monotonic_ns(), self.rotor.truth(self.law()),
                                       self.is_enabled()))
                else:
                    self._sink.put(self._truth_ch, time.monotonic_ns(), self.truth(now))
        return replies, cyclic

    def answer(self, msg: can.Message | None, now: float) -> list[can.Message]:
        """`exchange` as the messages a bus hands back at once (the drive in its host's thread,
        `sim.drives.teleop_sim`): the replies, the cyclic frames, and an error frame while a
        bus_error fault is on. The timers run for `msg` None only: the bus runs them on its own
        clock (`teleop_sim.TIMERS_S`), not on each frame as well."""
        replies, cyclic = self.exchange(msg, now, timers=msg is None)
        out = [to_message(f) for f in (*replies, *cyclic)]
        self.replies += len(out)
        if (err := self.error_frame(now)) is not None:
            out.append(err)
        return out

    # -- shared parts ------------------------------------------------------------------------

    def _next_event_s(self) -> float:
        return self.c.io_poll_s

    def cyclic_period_s(self) -> float:
        """The shortest period of the frames the drive sends by itself (inf: none)."""
        return math.inf

    def fault_active(self, now: float) -> str:
        """The injected fault in force now: `fault_after_s` counts from the last enable."""
        if self.fault == "none" or self.fault_after_s <= 0:
            return self.fault
        if self.enabled_at is None:
            return "none"
        return self.fault if now - self.enabled_at >= self.fault_after_s else "none"

    def _send(self, frames: list[Frame], delay: bool) -> None:
        lat = self.c.sim.reply_latency_s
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
        if self.fault != "bus_error" or self.fault_active(now) != "bus_error":
            return None
        return can.Message(arbitration_id=ERROR_FRAME_ID, is_error_frame=True,
                           is_extended_id=True, data=bytes(8))

    def law(self) -> tuple | None:
        """The drive's torque law now (subclasses): (p, v, kp, kd, t, t_max, p_zero) of
        τ = kp (p − (p_meas − p_zero)) + kd (v − v_meas) + t within ±t_max, or None: no torque."""
        return None

    def tau_nm(self) -> float:
        """The torque (N·m) the drive applies now."""
        return self.rotor.tau_nm(self.law())

    def torque_units(self, now: float) -> float:
        """Force units the drive applies now."""
        return to_controller(self.c, 0.0, 0.0, self.tau_nm())[2]

    # the rotor's state, in controller units (deg, deg/s) and the plant's time
    x = property(lambda self: self.rotor.x, lambda self, x: setattr(self.rotor, "x", x))
    v = property(lambda self: self.rotor.v, lambda self, v: setattr(self.rotor, "v", v))
    t_last = property(lambda self: self.rotor.t_last,
                      lambda self, t: setattr(self.rotor, "t_last", t))
    sim_t = property(lambda self: self.rotor.sim_t)
    op_t0 = property(lambda self: self.rotor.op_t0)   # sim_t of the first enable: the profile's 0

    def op_time(self, sim_t: float) -> float:
        """The operator profile's time at plant time `sim_t` (0 until the first enable)."""
        t0 = self.rotor.op_t0
        return 0.0 if t0 is None else sim_t - t0

    def env_force(self, x: float, v: float, sim_t: float) -> float:
        """External force on the plant (force units): the wall and/or the operator, or none."""
        return self.rotor.force(x, v, sim_t)

    def started(self) -> None:
        """Called (under the lock) when the drive enables: the first one starts the operator."""
        self.rotor.start()

    def is_enabled(self) -> bool:
        return False

    def truth(self, now: float) -> dict[str, float]:
        return truth_record(self.rotor.truth(self.law()), self.is_enabled())

    def _advance(self, now: float) -> None:
        """Integrate the plant from the last call to now, the drive's torque law per step (at
        most 50 ms at once: a stalled thread must not blow up the plant)."""
        self.rotor.advance(now, self.law())

    def drive_state(self) -> tuple[float, float]:
        """(p rad, v rad/s) the drive's encoder reads."""
        return self.rotor.drive_state()

    def _handle(self, msg: can.Message, now: float) -> list[Frame]:
        raise NotImplementedError

    def _timers(self, now: float) -> list[Frame]:
        return []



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
        bus_thread_priority(c.sim.rt_priority, "simulated drives")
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


class SimBus(_Served):
    """Any number of simulated drives of one protocol on one bus, served by one thread: what an
    arm's bus looks like to its host. Frames are routed by the drives' `route` (an MIT command
    id; Damiao service frames on 0x7FF to every drive, each takes its own); the replies of all
    frames drained in one wake-up go out together after one `can.sim.reply_latency_s`, as CAN
    FD frames when the bus is FD (`can.fd` of the first drive: a Damiao drive set to CAN FD
    answers in FD)."""

    _thread_name = "sim-can-bus"

    def __init__(self, protocol: str, cfgs: list[Config], bus: can.BusABC | None = None) -> None:
        if not cfgs:
            raise TeleopError("a simulated bus needs at least one drive")
        self.c = cfgs[0].can
        self._own_bus = bus is None
        self.bus = open_bus(self.c) if bus is None else bus
        self.fd = self.c.fd
        cls = drive_class(protocol)
        self.motors = [cls(cfg, self.bus) for cfg in cfgs]
        self._route = cls.route
        self.by_address: dict[int, SimCanMotor] = {}
        for m in self.motors:
            if m.address in self.by_address:
                raise TeleopError(f"two simulated drives answer at address 0x{m.address:03X}")
            self.by_address[m.address] = m
        self.received = 0
        self.replies = 0
        self._stop = threading.Event()

    def __enter__(self) -> "SimBus":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def stop(self) -> None:
        self._join()
        for m in self.motors:
            m.stop()                    # their traces; the bus is not theirs
        if self._own_bus:
            self.bus.shutdown()

    def cyclic_period_s(self) -> float:
        return min(m.cyclic_period_s() for m in self.motors)

    def _addressed(self, msg: can.Message) -> list[SimCanMotor]:
        to = self._route(msg)
        if to is None:
            return []
        if to == protocols.BROADCAST:
            return self.motors
        m = self.by_address.get(to)
        return [m] if m is not None else []

    def answer(self, msg: can.Message | None, now: float) -> list[can.Message]:
        """What the bus hands back at once for `msg` (None: every drive's timers), as `run`
        sends it (`sim.drives.teleop_sim`)."""
        out = self._frames(msg, now)
        self.replies += len(out)
        return [to_message(f, self.fd) for f in out]

    def _frames(self, msg: can.Message | None, now: float) -> list[Frame]:
        """The frames the drives answer `msg` with: its drives' replies and cyclic frames, or
        for None every drive's timers' frames."""
        if msg is None:
            return [f for m in self.motors for f in m.exchange(None, now)[1]]
        out: list[Frame] = []
        for m in self._addressed(msg):
            replies, cyclic = m.exchange(msg, now)
            out += replies + cyclic
            self.received += 1
        return out

    def run(self, duration_s: float | None = None) -> None:
        bus_thread_priority(self.c.sim.rt_priority, "simulated bus")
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
                lat = self.c.sim.reply_latency_s
                if lat > 0:
                    time.sleep(lat)
                for f in out:
                    try:
                        self.bus.send(to_message(f, self.fd), timeout=self.c.send_timeout_s)
                        self.replies += 1
                    except (can.CanError, OSError, ValueError):
                        pass


@functools.cache
def drive_class(protocol: str) -> type[SimCanMotor]:
    """The simulated drive of `protocol`: its frame handling (`Protocol.drive`) over the plant,
    timing and faults of `SimCanMotor`. An unknown name lists the valid ones."""
    frames = protocols.get(protocol).drive()
    return type(f"Sim{frames.__name__}", (frames, SimCanMotor), {})


def make_sim_can_motor(protocol: str, cfg: Config, bus: can.BusABC | None = None) -> SimCanMotor:
    return drive_class(protocol)(cfg, bus)
