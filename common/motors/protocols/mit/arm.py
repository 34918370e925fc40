"""An arm over CAN: `CanArm` drives N MIT joints on one or more buses, as one actuator.

Each joint is a `CanConfig` of its own (bus, id, profile, direction, offset, limits); joints
whose `interface` and `channel` agree share one python-can bus. Before any bus opens, every
bus's load is computed from its frames, bitrates and the loop rate (`common.motors.busload`),
and a bus above `can.max_bus_load` is refused with one line saying what would fit.

Per tick, OpenArm's way: `command(u)` sends every joint's torque frame on every bus back to back
(send all), then `read()` collects the replies (waiting up to `can.collect_timeout_s` for all of
them when it is > 0) and returns arrays over joints. One receiver per bus: a bus thread
(`can.io_mode = "thread"`) or the caller's thread draining it in `read()` (`"poll"`); one monitor
thread runs the host watchdog. Frames are CAN FD with bit-rate switch on a bus with `can.fd`,
which every drive on it must speak (Damiao).

Safety acts on the whole arm: one joint's fault (missed replies, a limit, its temperature, a
drive fault, the bus's errors, the watchdog) disables every motor of the side, and `read().fault`
names the joint, the value and the limit; the next `command()` raises `ActuatorError` with it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import can
import numpy as np

from common.actuator import ActuatorBase
from common.config import CanConfig, Config
from common.errors import ActuatorError, ConfigError
from common.motors import busload
from common.motors.driver import (NS, CanSafety, arrival_ns, bus_fix, bus_key,
                                  check_commandable, clamp_torque_nm, enable_position_error,
                                  error_frame_text, limit_breach, open_bus, receive_loop,
                                  stop_receiver, to_controller, to_message)
from common.motors.frame import Frame
from common.motors.protocols.mit import codec as mit
from common.motors.protocols.mit.keys import mit_profile, mit_reply_id
from common.runtime.histogram import CycleHistogram

log = logging.getLogger("teleop.can.arm")

# keys that describe a bus, not a joint: every joint on one bus must agree on them
BUS_KEYS = ("bitrate", "fd", "data_bitrate", "bus_options", "io_mode", "max_bus_load",
            "bus_load_stuffing")
DEFAULT_BITRATE = 1_000_000      # what the load check assumes when can.bitrate is 0 (§1.6)


class ArmFeedback(NamedTuple):
    """One reading of every joint, in controller units (arrays over joints)."""
    position: np.ndarray     # deg
    velocity: np.ndarray     # deg/s
    torque: np.ndarray       # force units the drives report
    t_ns: np.ndarray         # int64, perf_counter_ns of each joint's newest reply
    fresh: np.ndarray        # bool: a new reply since the previous read
    fault: str = ""


def group_joints(joints: Sequence[CanConfig]) -> dict[tuple[str, str], list[int]]:
    """Joint indices per bus, in joint order; a bus's joints must agree on `BUS_KEYS` and
    must not share command or reply ids."""
    groups: dict[tuple[str, str], list[int]] = {}
    for i, c in enumerate(joints):
        groups.setdefault(bus_key(c), []).append(i)
    for key, idx in groups.items():
        first = joints[idx[0]]
        for i in idx[1:]:
            for k in BUS_KEYS:
                if getattr(joints[i], k) != getattr(first, k):
                    raise ConfigError(f"joint {i}: can.{k} = {getattr(joints[i], k)!r} differs "
                                      f"from joint {idx[0]}'s {getattr(first, k)!r} on the same "
                                      f"bus {key[0]}:{key[1]}")
        seen: dict[int, str] = {}
        for i in idx:
            c = joints[i]
            prof = mit_profile(c)
            ids = [("command", prof.cmd_id(c.motor_id))]
            if prof.match_arbitration:
                ids.append(("reply", mit_reply_id(c, prof)))
            for what, a in ids:
                if a in seen:
                    raise ConfigError(f"joint {i}: {what} id 0x{a:03X} (can.motor_id "
                                      f"{c.motor_id}) is already joint {seen[a]} on bus "
                                      f"{key[0]}:{key[1]}")
                seen[a] = f"{i}'s {what} id"
        if first.fd:
            for i in idx:
                prof = mit_profile(joints[i])
                if prof.vendor not in mit.FD_VENDORS:
                    raise ConfigError(f"joint {i}: can.fd = true on bus {key[1]}, but profile "
                                      f"{joints[i].profile!r} ({prof.vendor}) speaks classic CAN "
                                      f"only")
    return groups


def joint_frames(c: CanConfig) -> tuple[busload.FrameSpec, ...]:
    """What one MIT joint puts on its bus per tick: an 8-byte command and its reply."""
    return (busload.FrameSpec(8), busload.FrameSpec(mit_profile(c).reply_dlc))


def bus_plans(joints: Sequence[CanConfig]) -> list[busload.BusPlan]:
    """What each bus must carry per tick, for `busload.check`."""
    plans = []
    for (_, channel), idx in group_joints(joints).items():
        c = joints[idx[0]]
        timing = busload.BusTiming(c.bitrate or DEFAULT_BITRATE, c.fd, c.data_bitrate)
        profs = [mit_profile(joints[i]) for i in idx]
        plans.append(busload.BusPlan(
            channel, timing,
            tuple(joint_frames(joints[i]) for i in idx),
            fd_capable=all(p.vendor in mit.FD_VENDORS for p in profs), protocol="MIT"))
    return plans


def check_bus_load(joints: Sequence[CanConfig], rate_hz: float) -> dict[str, float]:
    """Every bus's load at `rate_hz`; ConfigError (one line) for a bus above its limit."""
    out = {}
    for plan, c in zip(bus_plans(joints), _first_of_each_bus(joints)):
        out[plan.name] = busload.check(plan, rate_hz, c.max_bus_load, c.bus_load_stuffing)
    return out


def _first_of_each_bus(joints: Sequence[CanConfig]) -> list[CanConfig]:
    return [joints[idx[0]] for idx in group_joints(joints).values()]


class _Joint:
    """One motor's codec state, frames and reply bookkeeping (touched under the arm's lock)."""

    def __init__(self, index: int, name: str, c: CanConfig) -> None:
        self.i = index
        self.c = c
        self.prof = mit_profile(c)
        self.cmd_id = self.prof.cmd_id(c.motor_id)
        self.reply_id = mit_reply_id(c, self.prof)
        self.label = (f"joint {index} {name!r} ({c.profile} id 0x{c.motor_id:02X} on "
                      f"{c.interface}:{c.channel})")
        self.rx = mit.receiver(self.prof, c.motor_id, self.reply_id, c.unwrap_position)
        self.residual = 0.0
        self.pending: deque[int] = deque(maxlen=1024)
        self.consec_missed = 0
        self.replies = 0
        self.missed = 0
        self.last_reply: mit.MitFeedback | None = None
        self.reg_pending = False
        self.temperature_c = math.nan
        mid = c.motor_id
        self.f_disable = mit.special_frame(self.prof, mid, mit.DISABLE)
        self.f_enable = mit.special_frame(self.prof, mid, mit.ENABLE)
        self.f_clear = mit.special_frame(self.prof, mid, mit.CLEAR_ERROR)
        self.f_limp = mit.torque_frame(self.prof, mid, 0.0)

    def torque_frame(self, t_nm: float) -> Frame:
        f, self.residual = mit.torque_command(self.prof, self.c.motor_id, t_nm,
                                              self.c.torque_rounding, self.residual)
        return f


class ArmBus:
    """One python-can bus and the joints on it: sends a batch, receives and decodes replies."""

    def __init__(self, arm: "CanArm", joints: list[_Joint], bus: can.BusABC | None) -> None:
        self.arm = arm
        self.joints = joints
        self.c = joints[0].c
        self.name = f"{self.c.interface}:{self.c.channel}"
        self.fd = self.c.fd
        self._own = bus is None
        self.bus = open_bus(self.c) if bus is None else bus
        self.by_reply: dict[int, list[_Joint]] = {}
        for j in joints:
            self.by_reply.setdefault(j.reply_id, []).append(j)
        self.poll = self.c.io_mode == "poll"
        self.outstanding: set[int] = set()      # joints yet to answer the last batch
        self.batch_ns = 0
        self.cycle = CycleHistogram()           # batch sent → last reply in (status, tests)
        self.bus_errors = 0
        self.sent = 0
        self.send_errors = 0
        self.foreign = 0
        self._rx_lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if not self.poll:
            self._thread = threading.Thread(target=self._io_loop, name=f"can-arm-{self.name}",
                                            daemon=True)
            self._thread.start()

    def send(self, frames: Sequence[Frame], count: bool = True) -> None:
        for f in frames:
            try:
                self.bus.send(to_message(f, self.fd), timeout=self.c.send_timeout_s)
                self.sent += 1
            except (can.CanError, OSError, ValueError) as err:
                self.send_errors += 1
                if count:
                    self.bus_error(f"send of {f.hex()} failed: {err}{bus_fix(self.c, err)}")
                else:
                    log.warning("%s: send of %s failed: %s", self.name, f.hex(), err)

    def bus_error(self, what: str) -> None:
        self.bus_errors += 1
        if self.bus_errors > self.c.max_bus_errors:
            self.arm._trip(f"bus {self.name}: {self.bus_errors} bus errors (max_bus_errors "
                           f"{self.c.max_bus_errors}); last: {what}")

    def handle(self, msg: can.Message, now_ns: int) -> None:
        if msg.is_error_frame:
            self.bus_error(error_frame_text(self.c, msg))
            return
        if msg.is_remote_frame or msg.is_extended_id:
            self.foreign += 1
            return
        for j in self.by_reply.get(msg.arbitration_id, ()):
            kind, fb, p, temp = j.rx.receive(msg.arbitration_id, msg.data, j.reg_pending)
            if kind == mit.RX_REGISTER:
                self.arm._register_reply(j)
                return
            if kind == mit.RX_STATE:
                self.arm._reply(self, j, fb, p, temp, now_ns)
                return
        self.foreign += 1

    def pump(self, first_timeout_s: float) -> int:
        """Drain the bus (the first recv waits up to `first_timeout_s`); frames seen."""
        got = (self._rx_lock.acquire(timeout=first_timeout_s) if first_timeout_s > 0
               else self._rx_lock.acquire(blocking=False))
        if not got:
            return 0
        n = 0
        limit = self.c.io_poll_max_frames * len(self.joints)
        try:
            timeout = first_timeout_s
            while n < limit and not self.arm._stop.is_set():
                try:
                    msg = self.bus.recv(timeout=timeout)
                except (can.CanError, OSError, ValueError) as err:
                    self.bus_error(f"receive failed: {err}{bus_fix(self.c, err)}")
                    break
                if msg is None:
                    if self.arm._enabled:
                        self.arm._check_replies(self.joints, time.perf_counter_ns())
                    break
                n += 1
                timeout = 0.0
                self.handle(msg, arrival_ns(msg, time.perf_counter_ns(), time.time_ns()))
        except Exception as err:         # noqa: BLE001 - a decoding bug is a safe stop
            self.arm._trip(f"bus {self.name}: receive failed: {type(err).__name__}: {err}")
            log.exception("%s: receive", self.name)
        finally:
            self._rx_lock.release()
        return n

    def _io_loop(self) -> None:
        def tick(now: int) -> None:
            if self.arm._enabled:
                self.arm._check_replies(self.joints, now)
        receive_loop(self.c, self.bus, self.arm._stop, self.name,
                     lambda msg, now: self.handle(msg, arrival_ns(msg, now, time.time_ns())),
                     tick, self.bus_error, lambda why: self.arm._trip(f"bus {self.name}: {why}"),
                     log)

    def stop(self) -> None:
        stop_receiver(self.name, self.bus, self._own, self._rx_lock, self._thread)


class CanArm(CanSafety, ActuatorBase):
    """N MIT joints on their buses as one actuator with array read/command (see module doc)."""
    kind = "can_arm"
    _trip_log = log
    _trip_what = "safe stop (all joints)"

    def __init__(self, joints: Sequence[CanConfig], role: str, period_s: float, *,
                 names: Sequence[str] | None = None,
                 buses: Mapping[tuple[str, str], can.BusABC] | None = None) -> None:
        if not joints:
            raise ConfigError("an arm needs at least one joint")
        self.role = self.name = role
        self.n = len(joints)
        self.rate_hz = 1.0 / period_s
        groups = group_joints(joints)
        self.bus_load = check_bus_load(joints, self.rate_hz)   # before any bus opens
        names = list(names) if names is not None else [f"{role}{i}" for i in range(self.n)]
        if len(names) != self.n:
            raise ConfigError(f"an arm of {self.n} joints got {len(names)} names")
        self.joints = [_Joint(i, names[i], c) for i, c in enumerate(joints)]
        self.label = f"arm {role!r} ({self.n} joints on {len(groups)} bus(es))"
        self._cond = threading.Condition()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._enabled = False
        self._fault = ""
        self._last_cmd_ns = 0
        self.watchdog_s = min(c.watchdog_timeout_s for c in joints)
        self.x = np.full(self.n, np.nan)
        self.v = np.full(self.n, np.nan)
        self.u = np.full(self.n, np.nan)
        self.t_ns = np.zeros(self.n, dtype=np.int64)
        self.fresh = np.zeros(self.n, dtype=bool)
        self.clamped = 0
        self.buses: list[ArmBus] = []
        try:
            for key, idx in groups.items():
                given = None if buses is None else buses.get(key)
                self.buses.append(ArmBus(self, [self.joints[i] for i in idx], given))
        except BaseException:
            self._stop.set()
            for b in self.buses:
                b.stop()
            raise
        self._poll = [b for b in self.buses if b.poll]
        for b in self.buses:
            b.start()
        self._monitor = threading.Thread(target=self._watchdog_loop, name=f"can-arm-{role}",
                                         daemon=True)
        self._monitor.start()

    # -- actuator (arrays over joints) ---------------------------------------------------------

    def enable(self) -> None:
        """Bring every drive up (all-zero command first), or disable all and raise saying why."""
        self._begin_enable()
        try:
            self._enable_sequence()
        except ActuatorError:
            self.disable()
            raise
        for j in self.joints:
            why = enable_position_error(j.label, j.c, self.x[j.i])
            if why:
                self.disable()
                raise ActuatorError(why)
        with self._cond:
            self._last_cmd_ns = time.perf_counter_ns()
            for j in self.joints:
                j.consec_missed = 0
        log.info("%s enabled", self.label)

    def read(self) -> ArmFeedback:
        """Every joint's newest reply; with `can.collect_timeout_s` > 0 it first waits (that
        long at most) for every joint to answer the last command."""
        for b in self._poll:
            b.pump(0.0)
        wait = self.joints[0].c.collect_timeout_s
        if wait > 0 and self._enabled:
            self._collect(wait)
        with self._cond:
            fresh = self.fresh.copy()
            self.fresh[:] = False
            return ArmFeedback(self.x.copy(), self.v.copy(), self.u.copy(), self.t_ns.copy(),
                               fresh, self._fault)

    def command(self, u: Sequence[float] | np.ndarray) -> None:
        """Send every joint's torque for `u` (force units, clamped per joint), all buses' frames
        back to back; ActuatorError after a safe stop."""
        u = np.asarray(u, dtype=float)
        if u.shape != (self.n,):
            raise ActuatorError(f"{self.label}: command of shape {u.shape}, expected ({self.n},)")
        if not np.all(np.isfinite(u)):
            bad = int(np.flatnonzero(~np.isfinite(u))[0])
            self._trip(f"{self.joints[bad].label}: non-finite command {u[bad]!r}")
            raise ActuatorError(self._fault)
        frames = []
        for j in self.joints:
            t_nm, clamped = clamp_torque_nm(j.c, float(u[j.i]))
            self.clamped += clamped
            frames.append(j.torque_frame(t_nm))
        with self._send_lock:
            check_commandable(self.label, self._fault, self._enabled, "command()")
            now = time.perf_counter_ns()
            with self._cond:
                self._last_cmd_ns = now
                for b in self.buses:
                    b.batch_ns = now
                    b.outstanding = {j.i for j in b.joints}
                    for j in b.joints:
                        j.pending.append(now)
            for b in self.buses:
                b.send([frames[j.i] for j in b.joints])

    def disable(self) -> None:
        """Limp and disable every joint on every bus (`can.disable_repeats` times); never raises."""
        with self._send_lock:
            self._enabled = False
            repeats = max(j.c.disable_repeats for j in self.joints)
            for _ in range(repeats):
                for b in self.buses:
                    b.send([f for j in b.joints for f in (j.f_limp, j.f_disable)], count=False)

    def _release(self) -> None:
        self._stop.set()
        if self._monitor.is_alive() and self._monitor is not threading.current_thread():
            self._monitor.join(timeout=1.0)
        for b in self.buses:
            b.stop()

    @property
    def fault(self) -> str:
        return self._fault

    def status(self) -> dict[str, Any]:
        """Counters per joint and per bus, the computed loads and the fault (not for the loop)."""
        with self._cond:
            return dict(
                enabled=self._enabled, fault=self._fault, clamped=self.clamped,
                bus_load=dict(self.bus_load),
                joints=[dict(label=j.label, replies=j.replies, missed=j.missed,
                             temperature_c=j.temperature_c) for j in self.joints],
                buses={b.name: dict(sent=b.sent, send_errors=b.send_errors,
                                    bus_errors=b.bus_errors, foreign=b.foreign,
                                    cycle_us=b.cycle.summary()) for b in self.buses})

    # -- enable --------------------------------------------------------------------------------

    def _request(self, frames: Mapping[int, Frame], what: str) -> None:
        """Send one frame to each joint named (all buses), wait for every joint's reply."""
        if not frames:
            return
        with self._cond:
            before = {i: self.joints[i].replies for i in frames}
            now = time.perf_counter_ns()
            for i in frames:
                self.joints[i].pending.append(now)
        with self._send_lock:
            for b in self.buses:
                b.send([frames[j.i] for j in b.joints if j.i in frames])
        timeout = max(self.joints[i].c.enable_timeout_s for i in frames)

        def answered() -> bool:
            return all(self.joints[i].replies > n for i, n in before.items())
        ok = self._wait(answered, timeout)
        if self._fault:
            raise ActuatorError(self._fault)
        if not ok:
            silent = [self.joints[i].label for i, n in before.items()
                      if self.joints[i].replies <= n]
            raise ActuatorError(f"{self.label}: no answer to {what} within {timeout} s from "
                                f"{'; '.join(silent)} (check power, wiring, bitrate, can.fd, "
                                f"ids and can.profile)")

    def _wait(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.perf_counter() + timeout_s
        while True:
            with self._cond:
                if pred() or self._fault:
                    return not self._fault
                left = deadline - time.perf_counter()
                if left <= 0:
                    return False
                if not self._poll:
                    self._cond.wait(min(left, 0.01))
                    continue
            step = min(left, self.joints[0].c.io_poll_s)
            for b in self._poll:
                b.pump(step / len(self._poll))

    def _enable_sequence(self) -> None:
        every = {j.i: j.f_disable for j in self.joints}
        self._request(every, "disable (FD)")
        latched = {j.i: j.f_clear for j in self.joints
                   if j.last_reply is not None and j.last_reply.status == mit.DM_TIMEOUT}
        self._request(latched, "clear error (FB)")     # a previous host stopped commanding
        for j in self.joints:
            st = j.last_reply.status if j.last_reply else None
            if st is not None and st not in (mit.DM_DISABLED, mit.DM_ENABLED):
                raise ActuatorError(f"{j.label}: drive in fault before enable: status 0x{st:X} "
                                    f"({mit.DM_STATUS.get(st, 'unknown')}); clear it and retry")
        regs = {j.i: mit.dm_write_register(j.c.motor_id, mit.DM_RID_TIMEOUT,
                                           round(j.c.drive_timeout_ms * 20))   # 50 µs ticks
                for j in self.joints if j.prof.vendor == "damiao" and j.c.drive_timeout_ms > 0}
        for i in regs:
            self.joints[i].reg_pending = True
        try:
            self._request(regs, "write of the TIMEOUT register")
        finally:
            for j in self.joints:
                j.reg_pending = False
        self._request({j.i: j.f_limp for j in self.joints}, "the all-zero command")
        with self._send_lock:
            self._enabled = True        # replies to FC are judged as from enabled drives
        self._request({j.i: j.f_enable for j in self.joints}, "enable (FC)")
        for j in self.joints:
            if j.prof.byte0 == "status_id" and j.last_reply.status != mit.DM_ENABLED:
                raise ActuatorError(f"{j.label}: drive did not enable (status "
                                    f"0x{j.last_reply.status:X}); is CTRL_MODE MIT?")

    # -- replies, limits, safe stop ------------------------------------------------------------

    def _register_reply(self, j: _Joint) -> None:
        with self._cond:
            j.reg_pending = False
            if j.pending:
                j.pending.popleft()
            j.replies += 1
            j.consec_missed = 0
            self._cond.notify_all()

    def _reply(self, b: ArmBus, j: _Joint, fb: mit.MitFeedback, p: float, temp: float | None,
               now_ns: int) -> None:
        """Joint `j`'s state reply `fb` (`p` its position unwrapped, `temp` its highest
        temperature)."""
        x, v, u = to_controller(j.c, p, fb.v, fb.t)
        with self._cond:
            if j.pending:
                j.pending.popleft()
            j.last_reply = fb
            j.replies += 1
            j.consec_missed = 0
            self.x[j.i], self.v[j.i], self.u[j.i] = x, v, u
            self.t_ns[j.i] = now_ns
            self.fresh[j.i] = True
            if temp is not None:
                j.temperature_c = temp
            if j.i in b.outstanding:
                b.outstanding.discard(j.i)
                if not b.outstanding:
                    b.cycle.add_ns(now_ns - b.batch_ns)
            enabled = self._enabled
            self._cond.notify_all()
        fault = mit.describe_fault(j.prof, fb, enabled) if enabled else ""
        why = fault or limit_breach(j.c, x, fb.v, temp, enabled)
        if why:
            self._trip(f"{j.label}: {why}")

    def _check_replies(self, joints: Sequence[_Joint], now_ns: int) -> None:
        worst: _Joint | None = None
        with self._cond:
            for j in joints:
                limit = j.c.reply_timeout_s * NS
                while j.pending and now_ns - j.pending[0] > limit:
                    j.pending.popleft()
                    j.missed += 1
                    j.consec_missed += 1
                if j.consec_missed > j.c.max_missed_replies and worst is None:
                    worst = j
        if worst is not None:
            self._trip(f"{worst.label}: {worst.consec_missed} replies missed in a row "
                       f"(max_missed_replies {worst.c.max_missed_replies}, reply_timeout_s "
                       f"{worst.c.reply_timeout_s:g})")

    def _collect(self, wait_s: float) -> None:
        def done() -> bool:
            return not any(b.outstanding for b in self.buses)
        self._wait(done, wait_s)

    def _watchdog_loop(self) -> None:
        self._watchdog_thread(min(j.c.io_watchdog_period_s for j in self.joints), self.watchdog_s)


def make_arm(cfg: Config, role: str) -> CanArm:
    """An MIT arm, `joints` > 1 (the protocol's `arm`): every joint's
    `can` section (the shared `[can]` with its `[[joint]]` keys on top) as one `CanArm` at the
    loop rate; a bus above its load limit is refused here, before any bus opens."""
    from common.config import joint_configs
    return CanArm([jc.can for jc in joint_configs(cfg)], role, cfg.runtime.period_s)
