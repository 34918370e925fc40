"""What every motor driver over python-can shares: the bus, unit conversion, and `CanMotor`,
the base of each protocol's driver (`common.motors.protocols`), a `common.actuator.Actuator`.

With `can.io_mode = "thread"` (the default) one background thread per motor owns the bus's
receive side: it decodes replies into the newest `Feedback`, runs the host watchdog and counts
missed replies and bus errors; `read()` only copies the newest feedback and never waits on the bus.
With `can.io_mode = "poll"` the caller's thread owns the bus (python-can's recommended pattern for
a request/response loop): `read()` drains it without waiting (`recv(timeout=0)`, at most
`can.io_poll_max_frames` frames) through the same frame, error and missed-reply handling, then
returns the newest feedback; `enable()` pumps the bus while it waits for replies; the background
thread never receives and only runs the host watchdog every `can.io_watchdog_period_s`. This saves
a GIL hand-off per received frame. In both modes the caller's thread sends its own command frames
(under a lock, so a safe stop can never be overtaken by a command).

Safety: commands are clamped to ±`can.max_torque_nm`; a measured velocity above
`can.max_velocity_rad_s`, a position outside the soft limits, a temperature above
`can.max_temperature_c`, a drive fault flag, more than `can.max_missed_replies` missed replies in a
row, more than `can.max_bus_errors` bus errors, or no `command()` for `can.watchdog_timeout_s`
while enabled: each is a *safe stop* — the disable frames go out at once, `read().fault` holds a
one-line reason naming the motor, the value and the limit, and the next `command()` raises
`ActuatorError` with it. `close()` (idempotent, also the context manager's exit and an `atexit`
hook) disables, stops the thread and releases the bus. After SIGKILL only the drive's own
watchdog helps: set `can.drive_timeout_ms` (Damiao) or the ODrive's watchdog.
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import logging
import math
import os
import threading
import time
import weakref
from typing import Any, Callable, Iterator

import can

from common.actuator import ActuatorBase, Feedback
from common.config import CanConfig, Config, parse_value
from common.errors import ActuatorError, BusError, ConfigError
from common.runtime.histogram import CycleHistogram
from common.runtime.signals import exit_path

from common.motors.frame import Frame

log = logging.getLogger("teleop.can")
TWO_PI = 2.0 * math.pi
NS = 1e9

_LIVE: "weakref.WeakSet[CanMotor]" = weakref.WeakSet()


@atexit.register
def _close_all() -> None:
    """Nothing stays enabled when the interpreter exits normally or on an exception."""
    with exit_path():
        for m in list(_LIVE):
            try:
                m.close()
            except Exception:      # noqa: BLE001 - exit path: keep closing the others
                log.exception("closing %s at exit failed", m.label)


def bus_thread_priority(priority: int, label: str) -> None:
    """Give the calling (bus) thread SCHED_FIFO `priority` when > 0 and allowed."""
    if priority <= 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as err:
        log.warning("%s: bus thread priority %d refused (%s)", label, priority, err)


# -- bus and frames --------------------------------------------------------------------------

def bus_kwargs(c: CanConfig) -> dict[str, Any]:
    kw: dict[str, Any] = {}
    for item in c.bus_options:
        k, v = item.split("=", 1)
        kw[k.strip()] = parse_value(v.strip())
    if c.bitrate:
        kw["bitrate"] = c.bitrate
    if c.fd:
        kw["fd"] = True
        if c.bitrate:
            kw["data_bitrate"] = c.data_bitrate
    return kw


CAN_ERR_BUSOFF = 0x040          # linux/can/error.h: an error frame's class bit for bus-off


class BusOff(can.CanOperationError):
    """The controller reported bus-off (an error frame with CAN_ERR_BUSOFF)."""


def raise_if_bus_off(msg: can.Message) -> None:
    """A command's own receive loop: a bus-off error frame ends it (`bus_faults` says what to
    do); other error frames are the driver's to count."""
    if msg.is_error_frame and msg.arbitration_id & CAN_ERR_BUSOFF:
        raise BusOff(f"the controller reported bus-off (error frame 0x{msg.arbitration_id:X})")


def send_request(bus: can.BusABC, f: Frame) -> None:
    """Drop what the bus has queued, then send `f`: a command's own request, whose reply is
    then the first that matches."""
    while bus.recv(timeout=0.0) is not None:
        pass
    bus.send(to_message(f))


def frames_within(bus: can.BusABC, wait_s: float) -> Iterator[can.Message]:
    """A command's own receive loop: the data frames `bus` receives within `wait_s` (what the
    caller does with each counts against it); remote and error frames are passed over, and a
    bus-off ends it (`raise_if_bus_off`)."""
    end = time.perf_counter() + wait_s
    while (left := end - time.perf_counter()) > 0:
        m = bus.recv(timeout=left)
        if m is None or m.is_remote_frame:
            continue
        if m.is_error_frame:
            raise_if_bus_off(m)
            continue
        yield m


def bus_fix(c: CanConfig, err: BaseException | None = None, bus_off: bool = False) -> str:
    """What to do about a bus failure (`err`'s errno, or a bus-off), as "; " + a sentence with
    the command that fixes it, or "" when nothing specific is known."""
    code = getattr(err, "error_code", None) or getattr(err, "errno", None)
    ch, rate = c.channel, c.bitrate or 1_000_000
    up = f"`sudo ip link set {ch} up type can bitrate {rate} restart-ms 100`"
    if bus_off or isinstance(err, BusOff):
        return (f"; the controller went bus-off (wiring, termination, a bitrate that differs "
                f"from the drives'): {up} brings it back by itself after 100 ms")
    if code == errno.ENODEV:
        return (f"; there is no interface {ch!r}: check the adapter and its name "
                f"(`ip link show`), then {up}")
    if code == errno.ENETDOWN:
        return f"; {ch} is down (or bus-off): {up}"
    if code == errno.ENOBUFS:
        return (f"; {ch}'s transmit queue is full: nothing acknowledges the frames (check power, "
                f"wiring and termination) or the queue is short "
                f"(`sudo ip link set {ch} txqueuelen 1000`)")
    return ""


@contextlib.contextmanager
def bus_faults(c: CanConfig, what: str):
    """A python-can or OS error inside is a `BusError` of one line naming the bus, `what` was
    being done and what to do."""
    try:
        yield
    except (can.CanError, OSError) as err:
        raise BusError(f"CAN bus {c.interface}:{c.channel}: {what} failed: "
                       f"{type(err).__name__}: {err}{bus_fix(c, err)}") from err


def open_bus(c: CanConfig) -> can.BusABC:
    """The python-can bus the config names; a bad name or a failure is one line."""
    valid = sorted(can.interfaces.VALID_INTERFACES)
    if c.interface not in valid:
        raise ConfigError(f"config key 'can.interface': {c.interface!r} is not a python-can "
                          f"interface; valid: {', '.join(valid)}")
    try:
        if c.interface == "udp_multicast" and c.udp_drop_own_frames:
            from common.motors.udp_bus import EchoFreeUdpMulticastBus
            return EchoFreeUdpMulticastBus(c.channel, **bus_kwargs(c))
        return can.Bus(interface=c.interface, channel=c.channel, **bus_kwargs(c))
    except (can.CanError, OSError, ValueError, TypeError, ImportError, NotImplementedError) as err:
        raise BusError(f"CAN bus {c.interface}:{c.channel} cannot be opened: "
                       f"{type(err).__name__}: {err}{bus_fix(c, err)}") from err


def bus_key(c: CanConfig) -> tuple[str, str]:
    """Which bus a joint is on: joints that agree on it share one python-can bus."""
    return c.interface, c.channel


def check_buses_open(cfg: Config, role: str = "") -> None:
    """Each CAN bus the joints name opens and is closed again: a missing interface or channel is
    its one line now, not once the peer is there. Opening a bus sends no frame."""
    from common.config import joint_configs
    first = {}                      # a bus's first joint, in joint order
    for jc in joint_configs(cfg):
        first.setdefault(bus_key(jc.can), jc.can)
    for c in first.values():
        open_bus(c).shutdown()


def error_frame_text(c: CanConfig, msg: can.Message) -> str:
    """An error frame as a bus error's one line (a bus-off says what brings the bus back)."""
    text = f"error frame 0x{msg.arbitration_id:X} {bytes(msg.data).hex(' ')}".rstrip()
    return text + bus_fix(c, bus_off=bool(msg.arbitration_id & CAN_ERR_BUSOFF))


def check_registers(spec: Any, cfg: Config, role: str,
                    report: Callable[[str, str], None]) -> None:
    """Every joint's drive registers against its config, before anything is enabled (a side
    before it waits for its peer, `teleop can zero`): a drive whose ranges or mode differ from
    what the config packs with would take every command scaled wrong, so a mismatch is a
    ConfigError of one line naming the joint, each register, the drive's and the config's
    value and the command that fixes it. What passed is `report`ed ("registers checked"), and
    once, a warning for the drives that cannot be read (their ranges unchecked)."""
    from common.config import joint_configs
    jcs = joint_configs(cfg)
    checked, unchecked, warnings = [], [], []
    for i, jc in enumerate(jcs):
        got = spec.check_registers(jc)
        if got is None:
            continue                        # the protocol has no ranges to check
        have, problems, warning = got
        c = jc.can
        who = (f"{role} joint {i}" if len(jcs) > 1 else role) + \
            f" ({c.interface}:{c.channel}, {spec.id_key} {getattr(c, spec.id_key)})"
        if problems:
            raise ConfigError(f"{who}: " + "; ".join(problems) + "; not enabling")
        if have:
            checked.append(who)
            if warning:
                warnings.append(f"{who}: {warning}")
        else:
            unchecked.append(warning)
    if checked:
        report("registers checked", f"{', '.join(checked)}: as configured")
    if unchecked:
        report("warning", unchecked[0] + (f" (and {len(unchecked) - 1} more joints)"
                                          if len(unchecked) > 1 else ""))
    for w in warnings:
        report("warning", w)


def to_message(f: Frame, fd: bool = False) -> can.Message:
    """The python-can message of a frame; `fd`: a CAN FD frame with bit-rate switch."""
    if f.is_remote_frame:
        return can.Message(arbitration_id=f.arbitration_id, is_extended_id=f.is_extended_id,
                           is_remote_frame=True, dlc=f.dlc or 0)
    if fd:
        return can.Message(arbitration_id=f.arbitration_id, data=f.data,
                           is_extended_id=f.is_extended_id, is_fd=True, bitrate_switch=True)
    return can.Message(arbitration_id=f.arbitration_id, data=f.data,
                       is_extended_id=f.is_extended_id)


def frame_of(msg: can.Message) -> Frame:
    """A python-can message as a frame (its one-line text: `Frame.hex`)."""
    return Frame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_remote_frame,
                 msg.dlc if msg.is_remote_frame else None)


# -- unit conversion (pure) ------------------------------------------------------------------

def to_controller(c: CanConfig, p_rad: float, v_rad_s: float, t_nm: float
                  ) -> tuple[float, float, float]:
    """Drive (rad, rad/s, N·m) → controller (deg, deg/s, force units)."""
    d = c.direction
    return (d * p_rad * c.position_deg_per_rad - c.zero_offset_deg,
            d * v_rad_s * c.position_deg_per_rad, d * t_nm / c.torque_nm_per_unit)


def to_drive(c: CanConfig, x_deg: float, v_deg_s: float, u: float) -> tuple[float, float, float]:
    """Controller (deg, deg/s, force units) → drive (rad, rad/s, N·m); inverse of to_controller."""
    d = c.direction
    return (d * (x_deg + c.zero_offset_deg) / c.position_deg_per_rad,
            d * v_deg_s / c.position_deg_per_rad, d * u * c.torque_nm_per_unit)


def clamp_torque_nm(c: CanConfig, u: float) -> tuple[float, bool]:
    """The drive torque (N·m) for `u` force units, clamped to ±`can.max_torque_nm`, and whether
    it was clamped (the single driver's and the arm's command path)."""
    t_nm = c.direction * u * c.torque_nm_per_unit
    if abs(t_nm) > c.max_torque_nm:
        return math.copysign(c.max_torque_nm, t_nm), True
    return t_nm, False


def check_commandable(label: str, fault: str, enabled: bool, what: str) -> None:
    """ActuatorError unless a command may go out: no safe stop, and enabled. The caller holds
    its send lock, so a safe stop's disable frames are never overtaken by a command."""
    if fault:
        raise ActuatorError(fault)
    if not enabled:
        raise ActuatorError(f"{label}: {what} while disabled; call enable() first")


# -- the shared driver -----------------------------------------------------------------------

def enable_position_error(label: str, c: CanConfig, x_deg: float) -> str:
    """Why a drive at `x_deg` may not be enabled (outside its soft limits), or ""."""
    if c.position_min_deg <= x_deg <= c.position_max_deg:
        return ""
    return (f"{label}: position {x_deg:.3f} deg is outside the soft limits "
            f"[{c.position_min_deg}, {c.position_max_deg}] deg; not enabling")


def limit_breach(c: CanConfig, x_deg: float, v_rad_s: float, temperature_c: float | None,
                 enabled: bool) -> str:
    """Which of a reply's limits is broken, or "": the temperature always, the velocity and
    the soft limits while enabled (the single driver's and the arm's safe stop)."""
    if temperature_c is not None and temperature_c > c.max_temperature_c:
        return (f"temperature {temperature_c:.0f} °C above max_temperature_c "
                f"{c.max_temperature_c:g} °C")
    if enabled and abs(v_rad_s) > c.max_velocity_rad_s:
        return f"velocity {v_rad_s:.3f} rad/s beyond max_velocity_rad_s {c.max_velocity_rad_s:g}"
    if enabled and not (c.position_min_deg <= x_deg <= c.position_max_deg):
        return (f"position {x_deg:.3f} deg outside the soft limits "
                f"[{c.position_min_deg:g}, {c.position_max_deg:g}] deg")
    return ""


def stop_receiver(name: str, bus: can.BusABC, own_bus: bool, rx_lock: threading.Lock,
                  thread: threading.Thread | None) -> None:
    """A bus's receive side ends: its bus thread is joined (unless this is it), then a bus of
    our own is shut down while no poll-mode recv() runs (`rx_lock`); never raises."""
    if thread is not None and thread.is_alive() and thread is not threading.current_thread():
        thread.join(timeout=1.0)
    got_rx = rx_lock.acquire(timeout=1.0)
    if own_bus:
        try:
            bus.shutdown()
        except Exception:      # noqa: BLE001 - exit path
            log.exception("%s: bus shutdown failed", name)
    if got_rx:
        rx_lock.release()


def receive_loop(c: CanConfig, bus: can.BusABC, stop: threading.Event, name: str,
                 handle: Callable[[can.Message, int], None], tick: Callable[[int], None],
                 bus_error: Callable[[str], None], trip: Callable[[str], None],
                 logger: logging.Logger = log) -> None:
    """A bus thread's loop (`can.io_mode = "thread"`) until `stop`: a frame received is
    `handle`d with its perf_counter time of receipt, `tick` runs the timers after every wake (a
    frame, or `can.io_poll_s`); a failed receive is a `bus_error`, anything else raised is a
    safe stop (`trip` a reason) and the loop goes on. `name` names the bus thread in the log."""
    bus_thread_priority(c.io_rt_priority, name)
    poll = c.io_poll_s
    while not stop.is_set():
        try:
            try:
                msg = bus.recv(timeout=poll)
            except (can.CanError, OSError, ValueError) as err:
                if stop.is_set():
                    break
                bus_error(f"receive failed: {err}{bus_fix(c, err)}")
                stop.wait(poll)
                continue
            now = time.perf_counter_ns()
            if msg is not None:
                handle(msg, now)
            tick(now)
        except Exception as err:     # noqa: BLE001 - the monitor must not die silently
            trip(f"bus thread failed: {type(err).__name__}: {err}")
            logger.exception("%s: bus thread", name)
            stop.wait(poll)


class CanSafety:
    """What a CAN actuator (a single drive, an arm) shares around its safe stop: the first
    reason is kept and wakes every waiter, then the disable frames go out at once, a later
    trip adds nothing; the host watchdog and its thread; enable()'s first step. Needs `label`,
    `_cond`, `_fault`, `_stop`, `_enabled`, `_last_cmd_ns`, `_closed`, `disable()`;
    `_trip_log` / `_trip_what` name it in the log."""
    label: str
    _cond: threading.Condition
    _fault: str
    _stop: threading.Event
    _enabled: bool
    _last_cmd_ns: int
    _closed: bool
    _trip_log = log
    _trip_what = "safe stop"

    def _trip(self, reason: str) -> None:
        with self._cond:
            if self._fault:
                return
            self._fault = reason
            self._cond.notify_all()
        self._trip_log.error("%s: %s", self._trip_what, reason)
        self.disable()        # type: ignore[attr-defined]

    def _begin_enable(self) -> None:
        """ActuatorError after close() or a safe stop; else no host watchdog until it is up."""
        if self._closed:
            raise ActuatorError(f"{self.label}: enable() after close()")
        if self._fault:
            raise ActuatorError(self._fault)
        with self._cond:
            self._last_cmd_ns = 0

    def _watch(self, now_ns: int, timeout_s: float) -> None:
        """The host watchdog: a safe stop when no command came for `timeout_s`."""
        last = self._last_cmd_ns
        if last and now_ns - last > timeout_s * NS:
            self._trip(f"{self.label}: no command for {(now_ns - last) / NS:.3f} s "
                       f"(watchdog_timeout_s {timeout_s:g})")

    def _watchdog_thread(self, period_s: float, timeout_s: float) -> None:
        """A thread that runs the host watchdog every `period_s` while enabled."""
        while not self._stop.wait(period_s):
            try:
                if self._enabled:
                    self._watch(time.perf_counter_ns(), timeout_s)
            except Exception as err:     # noqa: BLE001 - the monitor must not die silently
                self._trip(f"{self.label}: watchdog thread failed: {type(err).__name__}: {err}")
                self._trip_log.exception("%s: watchdog thread", self.label)


class CanMotor(CanSafety, ActuatorBase):
    """What the protocols' drivers share: bus thread, limits, watchdog, safe stop."""
    kind = "can"
    # a reply holds the drive's state when the command it answers arrived (request/response),
    # not when the reply was received: `teleop can identify` stamps states accordingly
    replies_answer_commands = False

    def __init__(self, cfg: Config, role: str, bus: can.BusABC | None = None) -> None:
        self.c = cfg.can
        self.role = role
        self.name = role
        self.label = self._label()
        self._own_bus = bus is None
        self._bus = open_bus(self.c) if bus is None else bus
        self._send_lock = threading.Lock()
        # the feedback's lock; the loop's own paths take it directly (a Condition's `with` is two
        # Python calls more, five times a tick), the waiters through `_cond`
        self._state_lock = threading.RLock()
        self._cond = threading.Condition(self._state_lock)
        self._enabled = False
        self._fault = ""
        self._stop = threading.Event()
        self._tripping = False
        self.counters = dict(sent=0, replies=0, missed=0, bus_errors=0, send_errors=0,
                             clamped=0, foreign=0)
        self._consec_missed = 0
        self._last_send_error = ""
        self.cycle = CycleHistogram()          # command → reply, for status() (not the loop)
        self._last_cmd_ns = 0
        self._fb = (math.nan, math.nan, math.nan, 0)
        self._fresh = False
        self.temperature_c = math.nan
        self._poll = self.c.io_mode == "poll"
        self._rx_lock = threading.Lock()       # poll mode: one receiver at a time
        _LIVE.add(self)
        target = self._watchdog_loop if self._poll else self._io_loop
        self._thread = threading.Thread(target=target, name=f"can-{role}", daemon=True)
        self._thread.start()

    # subclass hooks
    def _label(self) -> str:
        raise NotImplementedError

    def _on_frame(self, msg: can.Message, now_ns: int) -> None:
        raise NotImplementedError

    def _check_replies(self, now_ns: int) -> None:
        """Count missed replies (protocol-specific)."""

    def _disable_frames(self) -> list[Frame]:
        raise NotImplementedError

    def _torque_messages(self, t_nm: float) -> list[can.Message]:
        """The messages of one torque command (a tick's: built without a `Frame` between)."""
        raise NotImplementedError

    def _enable_sequence(self) -> None:
        raise NotImplementedError

    # -- Actuator --------------------------------------------------------------------------

    def enable(self) -> None:
        """Bring the drive up (all-zero command first), or raise ActuatorError saying why."""
        self._begin_enable()
        self._enable_sequence()
        if self._fault:
            raise ActuatorError(self._fault)
        why = enable_position_error(self.label, self.c, self._fb[0])
        if why:
            self.disable()
            raise ActuatorError(why)
        with self._cond:
            self._last_cmd_ns = time.perf_counter_ns()
            self._consec_missed = 0
        log.info("%s enabled", self.label)

    def read(self) -> Feedback:
        if self._poll and not self._stop.is_set():
            self._pump(0.0)
        with self._state_lock:
            x, v, u, t_ns = self._fb
            fresh, self._fresh = self._fresh, False
            return Feedback(x, v, u, t_ns, fresh, self._fault)

    def command(self, u: float) -> None:
        """Send the torque for `u` force units (clamped); ActuatorError after a safe stop."""
        if not math.isfinite(u):
            self._trip(f"{self.label}: non-finite command {u!r}")
            raise ActuatorError(self._fault)
        t_nm, clamped = clamp_torque_nm(self.c, u)
        if clamped:
            self.counters["clamped"] += 1
        msgs = self._torque_messages(t_nm)
        with self._send_lock:
            if self._fault or not self._enabled:    # the message is built only when it raises
                check_commandable(self.label, self._fault, self._enabled, f"command({u!r})")
            now = time.perf_counter_ns()
            with self._state_lock:
                self._last_cmd_ns = now
                self._note_request(now)
            for m in msgs:
                self._send_message(m)

    def disable(self) -> None:
        """Send the disable frames (always, even if already disabled); never raises.

        They go out `can.disable_repeats` times: disabling is idempotent, and a bus without
        hardware retransmission (udp_multicast, a lossy gateway) can drop a single frame."""
        with self._send_lock:
            self._enabled = False
            for _ in range(self.c.disable_repeats):
                for f in self._disable_frames():
                    self._send(f, count=False)

    def _release(self) -> None:
        self._stop.set()
        stop_receiver(self.label, self._bus, self._own_bus, self._rx_lock, self._thread)
        _LIVE.discard(self)

    def status(self) -> dict[str, Any]:
        """Counters, state and fault, for reports and logs (not for the loop)."""
        with self._cond:
            return dict(self.counters, enabled=self._enabled, fault=self._fault,
                        temperature_c=self.temperature_c, cycle_us=self.cycle.summary())

    @property
    def fault(self) -> str:
        return self._fault

    # -- internals ---------------------------------------------------------------------------

    def _note_request(self, now_ns: int) -> None:
        """Called (under _cond) when a command that expects a reply goes out."""

    def _send(self, f: Frame, count: bool = True) -> bool:
        return self._send_message(to_message(f), count)

    def _send_message(self, msg: can.Message, count: bool = True) -> bool:
        """Send one message; a failure counts as a send error and (`count`) a bus error."""
        try:
            self._bus.send(msg, timeout=self.c.send_timeout_s)
            self.counters["sent"] += 1
            return True
        except (can.CanError, OSError, ValueError) as err:
            self.counters["send_errors"] += 1
            self._last_send_error = f"{err}{bus_fix(self.c, err)}"
            what = frame_of(msg).hex()
            if count:
                self._bus_error(f"send of {what} failed: {err}{bus_fix(self.c, err)}")
            else:
                log.warning("%s: send of %s failed: %s", self.label, what, err)
            return False

    def _bus_error(self, what: str) -> None:
        self.counters["bus_errors"] += 1
        n = self.counters["bus_errors"]
        if n > self.c.max_bus_errors:
            self._trip(f"{self.label}: {n} bus errors (max_bus_errors {self.c.max_bus_errors}); "
                       f"last: {what}")

    def _wait(self, pred: Callable[[], bool], what: str, timeout_s: float | None = None) -> None:
        t = self.c.enable_timeout_s if timeout_s is None else timeout_s
        failed = self.counters["send_errors"]
        if self._poll:
            ok = self._pump_until(pred, t)
        else:
            with self._cond:
                ok = self._cond.wait_for(lambda: pred() or bool(self._fault), timeout=t)
        if self._fault:
            raise ActuatorError(self._fault)
        if not ok:
            self.disable()
            if self.counters["send_errors"] > failed:     # the bus, not the drive
                raise BusError(f"{self.label}: {what} could not be sent: "
                               f"{self._last_send_error}")
            raise ActuatorError(f"{self.label}: no answer to {what} within {t} s (check power, "
                                f"wiring, termination, bitrate, ids and can.profile; `teleop "
                                f"can scan` lists the ids that answer)")

    def _update(self, p_rad: float, v_rad_s: float, t_nm: float, now_ns: int,
                temperature_c: float | None) -> None:
        x, v, u = to_controller(self.c, p_rad, v_rad_s, t_nm)
        with self._state_lock:
            self._fb = (x, v, u, now_ns)
            self._fresh = True
            self.counters["replies"] += 1
            self._consec_missed = 0
            if temperature_c is not None:
                self.temperature_c = temperature_c
            enabled = self._enabled
            self._cond.notify_all()
        why = limit_breach(self.c, x, v_rad_s, temperature_c, enabled)
        if why:
            self._trip(f"{self.label}: {why}")

    def _handle(self, msg: can.Message, now: int) -> None:
        """One received frame: an error frame counts as a bus error, the rest is the protocol's."""
        if msg.is_error_frame:
            self._bus_error(error_frame_text(self.c, msg))
        else:
            self._on_frame(msg, now)

    def _io_loop(self) -> None:
        def tick(now: int) -> None:
            if self._enabled:
                self._watch(now, self.c.watchdog_timeout_s)
                self._check_replies(now)
        receive_loop(self.c, self._bus, self._stop, self.label, self._handle, tick,
                     self._bus_error, lambda why: self._trip(f"{self.label}: {why}"))

    # -- poll mode: the caller's thread owns the bus ------------------------------------------

    def _pump(self, first_timeout_s: float) -> int:
        """Drain the bus: the first recv waits up to `first_timeout_s`, the rest not at all, at
        most `can.io_poll_max_frames` frames; once empty, count missed replies. Returns frames seen."""
        got = (self._rx_lock.acquire(timeout=first_timeout_s) if first_timeout_s > 0
               else self._rx_lock.acquire(blocking=False))
        if not got:
            return 0                    # another thread is draining right now
        n = 0
        try:
            timeout = first_timeout_s
            drained = False
            while n < self.c.io_poll_max_frames:
                try:
                    msg = self._bus.recv(timeout=timeout)
                except (can.CanError, OSError, ValueError) as err:
                    if not self._stop.is_set():
                        self._bus_error(f"receive failed: {err}{bus_fix(self.c, err)}")
                    break
                if msg is None:
                    drained = True
                    break
                n += 1
                timeout = 0.0
                now = time.perf_counter_ns()
                self._handle(msg, arrival_ns(msg, now, time.time_ns()))
            if drained and self._enabled:
                # only once the queue is empty: a reply still queued is late, not missed
                self._check_replies(time.perf_counter_ns())
        except Exception as err:         # noqa: BLE001 - same as the bus thread: a safe stop
            self._trip(f"{self.label}: bus receive failed: {type(err).__name__}: {err}")
            log.exception("%s: bus receive", self.label)
        finally:
            self._rx_lock.release()
        return n

    def _pump_until(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        """Poll mode's wait for replies: pump the bus until `pred()` (or a fault) or timeout."""
        deadline = time.perf_counter() + timeout_s
        while True:
            with self._cond:
                if pred() or self._fault:
                    return True
            left = deadline - time.perf_counter()
            if left <= 0:
                return False
            self._pump(min(left, self.c.io_poll_s))

    def _watchdog_loop(self) -> None:
        """Poll mode's background thread: the host watchdog only; it never receives."""
        self._watchdog_thread(self.c.io_watchdog_period_s, self.c.watchdog_timeout_s)


def arrival_ns(msg: can.Message, now_ns: int, wall_ns: int) -> int:
    """When a frame polled at `now_ns` (perf_counter) reached the bus: its receive timestamp
    (wall clock: the kernel's on socketcan and udp_multicast, the send's on virtual) moved to
    perf_counter. So the CAN cycle and the feedback time do not include the wait for read().
    A timestamp in the future or more than `MAX_QUEUED_NS` old is not trusted: `now_ns`."""
    age = wall_ns - int(msg.timestamp * NS)
    return now_ns - age if 0 <= age <= MAX_QUEUED_NS else now_ns


MAX_QUEUED_NS = int(1 * NS)
