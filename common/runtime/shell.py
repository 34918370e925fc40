"""The thin I/O shell around `side_step`: one process, one side, one actuator, one link, one log.

Every tick: read the actuator, take the remote sample for this tick from the link, make one call
into the crate (`common.control.tick.Tick`: the pure side step and the instability guard, the tick
record's values and the message's bytes), command the actuator, send the message, hand the
`TickRecord` to the MCAP sink.
Nothing in the loop prints, formats text, waits on the network or touches the disk: its events
and a status line a second reach stderr through the console's thread (`common.runtime.console`).

The shell is handed its role, and how to open its link: it knows the link and the actuator by
their interfaces only (`publish`/`receive`/`stats`/`close`, `common.actuator.Actuator`).

Start: the side opens its link and, with its actuator still untouched, waits until the other
side has authenticated itself (`common.runtime.handshake`); only then does it open the actuator,
run its loop at its rate for a moment with the actuator untouched (`SideLoop.warm_up`: a slow
first tick is then no watchdog trip), enable the actuator (its watchdogs armed from here on) and
tick in WAITING (safe behaviour) until it hears the other side's state, then the
coupling ramps in and the experiment clock starts. Stop: at the end of `runtime.duration_s` of
experiment time, on SIGINT/SIGTERM, or when the other side announces that it stops; the actuator
is disabled and the log closed on every path, including an exception.
"""

from __future__ import annotations

import json
import math
import os
import platform
import socket
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from common.control import tick as tk
from common.actuator import check_actuator, open_actuator
from common.cli.helpers import jsonable
from common.config import Config, flatten_keys, to_dict, to_toml
from common.control import guard as gd
from common.control import side as sd
from common.control.arm import Stepper, stepper
from common.control.coupling import make_mode, resolve_mode
from common.control.role import Role
from common.errors import ActuatorError, ConfigError, TeleopError
from common.log.events import EventLog
from common.log.mcaplog import McapSink
from common.packet import (FLAG_REMOTE_TIMEOUT, FLAG_SAFE, FLAG_STOPPING, Packet, fault_kind,
                           tick_flags)
from common.runtime import faults as ft
from common.runtime.console import Console, Status, drive_temperature, torque_limit
from common.runtime.gains_fit import gains_warning
from common.runtime.handshake import await_peer, peer_not_heard, waiting_detail
from common.runtime.safe_stop import FaultStop, hold_before_disable
from common.runtime.pacer import Pacer, ThreadPriority, apply_gc_policy, configure_process, restore_gc
from common.runtime.records import JOINT_INDEX, EventKind, TickRecord, tick_fields
from common.runtime.signals import StopFlag, exit_path
from common.runtime.stream import StreamTap

NAN = math.nan
_new = tuple.__new__
WARMUP_S = 0.05      # the loop's ticks before the enable (`SideLoop.warm_up`)
# the crate's tick record's fields the shell fills in after the publish
T_S, TX_SEQ, COMPUTE_US = tk.T_S, tk.TX_SEQ, tk.COMPUTE_US
assert (TickRecord._fields[T_S], TickRecord._fields[TX_SEQ], TickRecord._fields[COMPUTE_US],
        len(TickRecord._fields)) == ("t_s", "tx_seq", "compute_us", tk.RECORD_LEN)


# the status flags of the message a side sends in each phase (`sd.Phase`'s order): safe
# behaviour in WAITING and SAFE, and in SAFE the remote not heard within link.timeout_ms
PHASE_FLAGS = (FLAG_SAFE, 0, 0, FLAG_SAFE | FLAG_REMOTE_TIMEOUT)


def _core_tick(p: Any, gp: gd.GuardParams, encoder: Any) -> Any:
    """The crate's tick for a side of these parameters, or None where the crate has no step
    for them (`SideParams.core`). With the link's `encoder` it encodes the message too (a link
    that takes encoded ones: `transport.link.Link.wire_header`)."""
    core = getattr(p, "core", None)
    return tk.Tick(core, gd.guard_core(gp), encoder, PHASE_FLAGS) if core is not None else None


def numeric_stats(d: dict) -> dict[str, Any]:
    """Nested statistics as flat numeric fields (what Foxglove's plot panel reads): booleans as
    0/1, non-finite numbers as null, strings and other values left out."""
    out: dict[str, Any] = {}
    for k, v in flatten_keys(d).items():
        if isinstance(v, bool):
            out[k] = int(v)
        elif isinstance(v, (int, float)):
            out[k] = v if math.isfinite(v) else None
    return out


class StatsChannel:
    """A statistics topic whose JSON Schema is the flattened keys of its first message."""

    def __init__(self, sink: McapSink, topic: str, schema: str):
        self.sink, self.topic, self.schema, self.cid = sink, topic, schema, None
        self.tap: StreamTap | None = None

    def put(self, t_ns: int, stats: dict) -> None:
        rec = numeric_stats(stats)
        if self.cid is None:
            self.cid = self.sink.channel(self.topic, self.schema,
                                         {k: "number" for k in rec})
        self.sink.put(self.cid, t_ns, rec)
        if self.tap is not None:
            self.tap.stats(self.topic, self.schema, t_ns, rec)


def _boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def versions() -> dict[str, str]:
    import importlib.metadata as md
    out = {"python": platform.python_version()}
    for pkg in ("teleop", "eclipse-zenoh", "mcap", "python-can", "numpy"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "?"
    return out


def log_path(cfg: Config, role: str, path: str | None) -> Path:
    if path:
        return Path(path)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(cfg.runtime.log_dir) / f"{role}-{cfg.link.session}-{stamp}.mcap"


def tick_schema_name(joints: int) -> str:
    """An arm's tick schema has its own name: its per-joint fields are arrays."""
    return "teleop.Tick" if joints == 1 else f"teleop.Tick{joints}"


class SideLog:
    """A side's MCAP log: metadata and config at open, the tick, event and statistics channels,
    and the events kept for the summary."""

    def __init__(self, cfg: Config, role: str, path: Path, console: Console | None = None):
        rt = cfg.runtime
        meta = {
            "run": {"role": role, "session": cfg.link.session, "host": socket.gethostname(),
                    "boot_id": _boot_id(), "pid": str(os.getpid()), "actuator": cfg.actuator.kind,
                    "estimator": cfg.estimator.kind, "delay_mode": resolve_mode(cfg, networked=True),
                    "period_s": str(rt.period_s),
                    # what the tick records' remote_a0..a2 hold in this delay mode
                    "aux_names": ",".join(make_mode(resolve_mode(cfg, networked=True)).aux_names)},
            "versions": versions(),
            "config": {k: json.dumps(v) for k, v in flatten_keys(to_dict(cfg)).items()},
        }
        self.path = path
        self.sink = McapSink(path, metadata=meta, flush_interval_s=rt.log_flush_interval_s,
                             queue_size=rt.log_queue)
        self.sink.attachment("config.toml", "application/toml", to_toml(cfg).encode())
        self.sink.attachment("config.json", "application/json", json.dumps(to_dict(cfg)).encode())
        self.tick = self.sink.channel(f"/{role}/tick", tick_schema_name(cfg.joints),
                                      tick_fields(cfg.joints))
        self._events = EventLog(self.sink, role)
        self.link = StatsChannel(self.sink, f"/{role}/link", "teleop.LinkStats")
        self.loop = StatsChannel(self.sink, f"/{role}/loop", "teleop.LoopStats")
        self.events: list[tuple[float, str, str]] = []
        self.console = console
        self.tap: StreamTap | None = None

    def attach(self, tap: StreamTap | None) -> None:
        """Hand what is logged to the live streams too (`common.runtime.stream`)."""
        self.tap = self.link.tap = self.loop.tap = tap

    def event(self, kind: str, detail: str = "", t_s: float = NAN) -> None:
        """One event: to the log, the console and the live streams (the same stream)."""
        self.events.append((t_s, kind, detail))
        t_ns = time.monotonic_ns()
        self._events.put(t_ns, kind, detail, t_s)
        if self.console is not None:
            self.console.event(kind, detail, t_s)
        if self.tap is not None:
            self.tap.event(t_ns, kind, detail, t_s)

    def close(self, summary: dict[str, Any]) -> None:
        summary["events"] = [{"t_s": t, "kind": k, "detail": d} for t, k, d in self.events]
        summary["log_dropped"] = self.sink.dropped
        # written through the writer's shut gate because too many waited (`McapSink.gate`)
        summary["log_ungated"] = self.sink.ungated
        self.sink.metadata("summary", {"json": json.dumps(jsonable(summary))})
        self.sink.close()


OpenLink = Callable[[Config, str], Any]
OpenStreams = Callable[[Config, str], list]


def run_side(role: Role, cfg: Config, open_link: OpenLink, log_file: str | None = None,
             stop: StopFlag | None = None, quiet: bool = False, status: str = "auto",
             open_streams: OpenStreams | None = None, pacer: Pacer | None = None,
             on_loop: Callable[["SideLoop"], None] | None = None) -> dict[str, Any]:
    """Run one side until its experiment ends or it is stopped; returns the summary.
    `open_link(cfg, role_name)` opens this side's end of the link; `open_streams(cfg,
    role_name)` its live streams (`common.runtime.stream`), before the motor is opened. Its
    events go to stderr as they happen, and a status line a second (`common.runtime.console`:
    `status`, `quiet`). `pacer`: the loop's, if not one of `runtime.period_s`; `on_loop(loop)`:
    called with the `SideLoop` before its first tick (a bench's, `sim.bench.side`: one that
    times each tick, and each part of it)."""
    stop = stop if stop is not None else StopFlag()
    rt = cfg.runtime
    st = stepper(cfg, role)
    console = Console(role.name, sys.stderr, status, quiet)
    log = SideLog(cfg, role.name, log_path(cfg, role.name, log_file), console)
    summary: dict[str, Any] = {"role": role.name, "log": str(log.path), "joints": cfg.joints,
                               "step": st.kind}
    if pacer is None:
        pacer = Pacer(rt.period_s, rt.spin_us, rt.align_ticks, rt.spin_adaptive)
    act = link = None
    try:
        # its config errors before the wait; the motor side reports its register check
        check_actuator(cfg.actuator.kind, cfg, role.name, report=log.event)
        if warning := gains_warning(cfg):
            log.event(EventKind.WARNING.value, warning)
        link = open_link(cfg, role.name)      # first: a key error opens no motor
        streams = open_streams(cfg, role.name) if open_streams else []
        if streams:
            log.attach(StreamTap(streams, cfg.live.queue, rt.period_s, log.sink.wall_offset_ns))
        for w in getattr(link, "warnings", []):
            log.event(EventKind.WARNING.value, w)
        log.event(EventKind.WAITING.value, waiting_detail(cfg))
        # no frame reaches the motor, not even a disable, before the peer proved itself
        waited = await_peer(role.name, cfg, link, stop)
        if waited is None:
            summary.update(stop_reason=f"signal {stop.reason}", ticks=0, experiment_s=0.0)
            log.event(EventKind.STOP.value, f"{summary['stop_reason']} before the other side "
                                            f"was authenticated; the actuator was not opened")
            return summary
        act = open_actuator(cfg.actuator.kind, cfg, role.name)
        io_prio = _configure(cfg, link, log)
        log.event("peer authenticated", f"epoch {link.stats(delays=False)['peer_epoch']:#018x} "
                                        f"after {waited:.3f} s of hellos")
        # everything slow before the enable (the collector's pass takes tens of ms in a side's
        # process, a first tick's first calls as much): from the enable on the host and drive
        # watchdogs are armed, and the first command must come within a period or two, not
        # after a start-up pause they would take for a fault
        apply_gc_policy(rt.gc)
        log.sink.gate(pacer)             # the writer works between ticks, not at a deadline
        if log.tap is not None:
            log.tap.gate(pacer)
        loop = SideLoop(role.name, cfg, st, act, link, log, pacer, io_prio, stop)
        if on_loop is not None:
            on_loop(loop)
        loop.warm_up(st.init)
        act.enable()
        fb = act.read()
        summary.update(loop.run(st.init(st.params, fb.position, fb.velocity)))
    except TeleopError as err:
        log.event(EventKind.ERROR.value, str(err))
        summary["error"] = str(err)
        raise
    finally:
        with exit_path():
            restore_gc()
            _release(act, link, log, pacer, summary)
            console.close()
            summary["console_dropped"] = console.dropped
    return summary


def _configure(cfg: Config, link: Any, log: SideLog) -> ThreadPriority:
    """The process's real-time settings and the link's I/O threads' priority, each logged
    (the link's own warnings are said at its open)."""
    rt = cfg.runtime
    setup = configure_process(rt.rt_priority, rt.cpu, rt.lock_memory, rt.switch_interval_s)
    prefixes = getattr(link, "io_thread_prefixes", ())
    io_prio = ThreadPriority(cfg.zenoh.rt_priority if prefixes else 0, prefixes)
    if io_prio.apply():
        setup.applied.append(f"zenoh threads at SCHED_FIFO {cfg.zenoh.rt_priority}")
    if io_prio.warning:
        setup.warnings.append(io_prio.warning)
    for w in setup.warnings:
        log.event(EventKind.WARNING.value, w)
    log.event(EventKind.START.value, "; ".join(setup.applied) or "no real-time settings applied")
    return io_prio


def _release(act: Any, link: Any, log: SideLog, pacer: Pacer, summary: dict[str, Any]) -> None:
    """Disable the actuator, close the link and the log (the exit path: runs whole)."""
    if act is not None:
        try:
            act.close()
            log.event(EventKind.DISABLED.value, f"actuator {act.name} disabled")
            summary["actuator_disabled"] = True
        except Exception as err:  # the disable path must not hide the first error
            log.event(EventKind.ERROR.value, f"actuator close: {err}")
            summary["actuator_disabled"] = False
        status = getattr(act, "status", None)
        if status is not None:      # CAN drivers: counters, fault, cycle time
            summary["actuator"] = status()
    if link is not None:
        summary["link"] = link.stats()
        log.link.put(time.monotonic_ns(), summary["link"])
        link.close()
    summary["loop"] = pacer.summary()
    if summary.get("ticks", 0):
        log.loop.put(time.monotonic_ns(), summary["loop"])   # a run shorter than a second has one
    if log.tap is not None:
        summary["stream"] = log.tap.close()
    log.close(summary)


class SideLoop:
    """The loop's own state between ticks, and one tick as a small state machine: the side
    waits for its peer (until `runtime.wait_for_peer_s`), runs the experiment clock from the
    first ramp-in, and on a stop request publishes the stop flag for `runtime.linger_s` before
    it ends (at once when the other side stops too)."""

    def __init__(self, role: str, cfg: Config, st: Stepper, act: Any, link: Any,
                 log: SideLog, pacer: Pacer, io_prio: ThreadPriority, stop: StopFlag):
        self.role, self.cfg, self.act, self.link, self.log = role, cfg, act, link, log
        self.p, self.step, self.restarted = st.params, st.step, st.restarted
        self.pacer, self.io_prio, self.stop = pacer, io_prio, stop
        rt = cfg.runtime
        self.dt = rt.period_s
        self.duration_ticks = int(round(rt.duration_s / self.dt)) if rt.duration_s > 0 else None
        self.wait_ticks = int(round(rt.wait_for_peer_s / self.dt))
        self.linger_ticks = int(round(rt.linger_s / self.dt))
        self.stats_every = max(1, int(round(1.0 / self.dt)))
        self.n = 0                                # ticks run
        self.last_tick: int | None = None         # the pacer's index of the previous tick
        self.exp_tick: int | None = None          # experiment ticks; None until first ramp-in
        self.stopping_left: int | None = None     # ticks left to publish the stop flag
        self.finished = False
        self.reason = ""
        self.warned_io = bool(io_prio.warning)    # said at start already
        self.joints = cfg.joints
        self.gp = gd.guard_params(cfg)
        # the crate's tick (step, guard, record and message in one call) where the crate has the
        # side's step; else the step and the guard one after the other, the record made here
        self.encodes = hasattr(link, "send_encoded")
        self.core = _core_tick(self.p, self.gp, link.encoder if self.encodes else None)
        self.encodes = self.encodes and self.core is not None
        self.guard = self.core.guard_init() if self.core is not None else gd.guard_init()
        self.fault = ""                           # this side's or its peer's fault, once known
        self.fault_stop: FaultStop | None = None  # announcing our own fault
        self.status_on = log.console is not None and log.console.status_on
        self.u_limit, self.u_peak = torque_limit(cfg), 0.0   # the status line's torque share

    def exp_time(self) -> float:
        return self.exp_tick * self.dt if self.exp_tick is not None else NAN

    def warm_up(self, init: Callable) -> None:
        """`WARMUP_S` of ticks at the loop's rate before the enable, the actuator untouched but
        read: the step, the guard and the record on a scratch state, so that the first calls'
        costs (imports, caches, allocations: tens of ms on a loaded host) fall before the
        watchdogs are armed. Nothing is commanded, published, received or logged; the ticks
        have a pacer of their own, so the run's loop statistics start at the enable."""
        pacer = Pacer(self.dt, self.cfg.runtime.spin_us, False, self.cfg.runtime.spin_adaptive)
        x0: Any = 0.0 if self.joints == 1 else np.zeros(self.joints)
        state = init(self.p, x0, x0)
        guard = self.core.guard_init() if self.core is not None else gd.guard_init()
        pacer.start()
        for _ in range(max(2, round(WARMUP_S / self.dt))):
            if self.stop:
                return
            t_start = pacer.wait()
            fb = self.act.read()
            truth = self.act.truth()
            if self.core is not None:
                state, guard, *_ = self.core_step(state, guard, x0, x0 * 0.0, truth, None, 0,
                                                  pacer.next_ns, t_start, None, 0)
                continue
            state, out = self.step(self.p, state, x0, x0 * 0.0, None, None, 0)
            guard, _ = gd.guard_step(self.gp, guard, out.u)
            self.record(fb, truth, None, state, out, 0, -1, t_start, pacer.next_ns)

    def run(self, state: sd.SideState) -> dict[str, Any]:
        self.pacer.start()
        while not self.finished:
            state = self.tick(state)
        self.log.event(EventKind.STOP.value, self.reason, self.exp_time())
        hold = None
        if self.cfg.runtime.stop_hold_s > 0 and (self.fault_stop is None or self.fault_stop.motor_ok):
            hold = hold_before_disable(self.cfg, self.act, self.pacer)
            self.log.event(EventKind.HOLD.value, f"held {hold['s']:.3f} s, moved at most "
                           f"{hold['max_drop_deg']:.3f} deg" + (f"; {hold['error']}" if "error" in hold
                                                                else ""), self.exp_time())
        done = max(self.exp_tick or 0, 0)
        if self.duration_ticks is not None:
            done = min(done, self.duration_ticks)
        pl = self.link.playout
        return {"stop_reason": self.reason, "ticks": self.n, "experiment_s": done * self.dt,
                "fault": self.fault, "stop_hold": hold,
                "playout": {"mode": self.cfg.link.playout, "late_ticks": pl.late,
                            "invalid_messages": pl.invalid}}

    def request_stop(self, reason: str) -> None:
        if self.stopping_left is None:
            self.reason = reason
            self.stopping_left = self.linger_ticks

    def tick(self, state: sd.SideState) -> sd.SideState:
        t_start = self.pacer.wait()
        if self.fault_stop is not None:
            self.finished = self.fault_stop.tick(self.act, self.link, self.pacer.index)
            return state
        # the record is stamped with its deadline: the time the states it holds belong to (a
        # stall between here and the put must not shift them on the time axis)
        deadline_ns = self.pacer.next_ns
        if self.stop:
            self.request_stop(f"signal {self.stop.reason}")
        tick = self.pacer.index
        missed = tick - self.last_tick - 1 if self.last_tick is not None else 0
        self.last_tick = tick
        if missed > 0:
            self.act.skipped(missed)
            if self.exp_tick is not None:
                self.exp_tick += missed     # experiment time is wall time, as the plant's is
        fb = self.act.read()
        truth = self.act.truth()          # the true state the reading belongs to
        rx = self.link.receive(tick)
        if self.link.peer_restart:     # the other side is a new process: ramp in again
            state = self.restarted(self.p, state, fb.position)
            self.log.event("peer restarted", f"epoch {self.link.peer_restart:#018x}", self.exp_time())
        if rx is not None and rx.flags & FLAG_STOPPING:
            self.peer_stopping()
        if rx is not None and (kind := fault_kind(rx.flags)) is not None:
            self.fault = self.reason = ft.peer_reason(ft.peer_name(self.p), kind)
            self.log.event(EventKind.ERROR.value, self.fault, self.exp_time())
            self.finished = True          # at once: the other side's motor is off already
            return state
        head = data = None
        if self.core is not None:
            # the message is encoded in the same call: its header now, its phase's flags there
            head = self.link.wire_header() if self.encodes else None
            flags = (FLAG_STOPPING if self.stopping_left is not None else 0) | tick_flags(tick)
            state, self.guard, u, packet, data, event, why, rec = self.core_step(
                state, self.guard, fb.position, fb.velocity, truth, rx, missed, deadline_ns, t_start,
                head, flags)
        else:
            state, out = self.step(self.p, state, fb.position, fb.velocity,
                                   rx.packet if rx else None, rx.age_s if rx else None, missed)
            self.guard, why = gd.guard_step(self.gp, self.guard, out.u)
            u, packet, event, rec = out.u, out.packet, out.event, None
        try:
            if why:
                raise ft.SafetyStop(f"{self.role}: {why}")
            self.act.command(u)
            if self.status_on:
                self.u_peak = max(self.u_peak, abs(u) if self.joints == 1
                                  else float(np.max(np.abs(u))))
        except ActuatorError as err:
            self.fault_stop = FaultStop(self.cfg, self.role, err, _new(Packet, packet), fb.position)
            self.fault = self.reason = self.fault_stop.reason
            self.log.event(EventKind.ERROR.value, self.fault, self.exp_time())
            return state
        if data is not None:
            tx_seq = self.link.send_encoded(data, head[0], head[1])
        else:
            tx_seq = self.link.publish(packet, self.flags(state.phase) | tick_flags(tick))
        if event:
            self.on_event(state.phase, event)
        if rec is None:
            rec = self.record(fb, truth, rx, state, out, missed, tx_seq, t_start, deadline_ns)
        else:
            # the three fields known only now (the experiment clock starts at PEER_HEARD)
            rec[T_S] = self.exp_time() if self.exp_tick is not None else -1.0
            rec[TX_SEQ] = tx_seq
            rec[COMPUTE_US] = (time.perf_counter_ns() - t_start) / 1e3
            rec = _new(TickRecord, rec)
        self.log.sink.put(self.log.tick, deadline_ns, rec)
        if self.log.tap is not None:
            self.log.tap.tick(deadline_ns, rec)
        if self.n % self.stats_every == self.stats_every - 1:
            self.periodic(state, rx)
        self.n += 1
        self.advance()
        return state

    def peer_stopping(self) -> None:
        """The other side ends (or has seen our stop flag and ends): end now, so its silence
        during our linger is not taken for a lost link."""
        if self.stopping_left != 0 and self.exp_tick is not None:
            if self.stopping_left is None:
                self.reason = "the other side stopped"
            self.stopping_left = 0

    def flags(self, phase: int) -> int:
        return PHASE_FLAGS[phase] | (FLAG_STOPPING if self.stopping_left is not None else 0)

    def on_event(self, phase: int, event: int) -> None:
        if event == sd.Event.PEER_HEARD and self.exp_tick is None:
            self.exp_tick = 0
            start_exp = getattr(self.act, "start_experiment", None)
            if start_exp is not None:
                start_exp()
        detail = sd.EVENTS[event]
        if event == sd.Event.LINK_LOST:
            detail += self.link.loss_cause()
        self.log.event(sd.PHASES[phase], detail, self.exp_time())

    def core_step(self, state: Any, guard: Any, x1: Any, x2: Any, truth: dict | None, rx: Any,
                  missed: int, deadline_ns: int, t_start: int, head: tuple | None, flags: int
                  ) -> tuple:
        """The crate's tick (`common.control.tick.Tick.run`): (state, guard, u, packet, message, event,
        why, record's values); the message encoded with `head` (`Link.wire_header`), None
        without. A coupled arm's modelled load is Pinocchio's, evaluated first."""
        load = sd.side_load(self.p, state, x1, x2) if self.p.load is not None else {}
        state, guard, u, packet, data, event, tripped, rec = self.core.run(
            state, guard, x1, x2, truth, rx, missed, self.n, self.link.newest_seq,
            self.link.playout, (t_start - deadline_ns) / 1e3, deadline_ns, head, flags, **load)
        why = gd.guard_reasons(self.gp, guard.values()) if tripped else ""
        return state, guard, u, packet, data, event, why, rec

    def record(self, fb: Any, truth: dict | None, rx: Any, state: sd.SideState,
               out: sd.SideOutput, missed: int, tx_seq: int, t_start: int, deadline_ns: int
               ) -> TickRecord:
        pl, d = self.link.playout, out.diag
        truths = ((truth["x"], truth["v"], truth["f_ext"], truth.get("x_h", NAN)) if truth
                  else (NAN,) * 4)
        # made as the tuple it is (a NamedTuple's __new__ is a Python call of 38 arguments);
        # the fields in TickRecord's order: the estimator output's first seven, the packet's six
        rec = _new(TickRecord, (
            self.exp_time() if self.exp_tick is not None else -1.0, self.n, missed, tx_seq,
            fb.position, fb.velocity, *truths, out.u, out.u_raw, *out.est[:7],
            *(rx.packet if rx is not None else (NAN,) * 6),
            rx.seq if rx else -1, rx.age_s if rx else NAN,
            self.link.newest_seq, pl.late, pl.behind, state.gain, int(state.phase),
            d[0], d[1], d[2],
            (time.perf_counter_ns() - t_start) / 1e3, (t_start - deadline_ns) / 1e3,
            deadline_ns))
        return rec if self.joints == 1 else self.arm_record(rec)

    def arm_record(self, rec: TickRecord) -> TickRecord:
        """An arm's record: every per-joint field an array of its joints (a value the step
        keeps one of for all joints, such as an estimator's unused zero, repeated), as the
        tick schema says."""
        n = self.joints
        row, nd = (n,), np.ndarray
        for i in JOINT_INDEX:
            v = rec[i]
            # orjson serialises contiguous arrays only
            if type(v) is not nd or v.shape != row or not v.flags.c_contiguous:
                break
        else:
            return rec              # every field a row already: the record as it is
        vals = list(rec)
        for i in JOINT_INDEX:
            v = vals[i]
            if not (isinstance(v, np.ndarray) and v.shape == row):
                vals[i] = np.full(n, v, dtype=float)
            elif not v.flags.c_contiguous:
                vals[i] = np.ascontiguousarray(v)
        return TickRecord._make(vals)

    def periodic(self, state: sd.SideState, rx: Any) -> None:
        """Once a second: counters only (the delay percentiles cost milliseconds here; each
        tick's record has its remote age, the end of the run the rest), and the status line's
        numbers, which the console's thread formats."""
        now = time.monotonic_ns()
        loop, link = self.pacer.summary(), self.link.stats(delays=False)
        self.log.loop.put(now, loop)
        self.log.link.put(now, link)
        if self.status_on:
            self.log.console.status(Status(
                sd.PHASES[state.phase], float(np.min(state.gain)), rx.age_s if rx else NAN,
                link["loss"], loop["overruns"], self.u_peak / self.u_limit,
                drive_temperature(self.act)))
            self.u_peak = 0.0
        # zenoh starts its receive and send threads once the peer connects
        if self.io_prio.apply():
            self.log.event(EventKind.REALTIME.value, f"{len(self.io_prio.done)} zenoh threads at "
                                                     f"SCHED_FIFO {self.io_prio.priority}")
        elif self.io_prio.warning and not self.warned_io:
            self.warned_io = True
            self.log.event(EventKind.WARNING.value, self.io_prio.warning)

    def advance(self) -> None:
        """The experiment clock, the wait for the peer, and the stop countdown."""
        if self.exp_tick is not None:
            self.exp_tick += 1
            if self.duration_ticks is not None and self.exp_tick >= self.duration_ticks:
                self.request_stop("experiment done")
        elif (self.stopping_left is None and self.n % self.stats_every == 0
              and (why := self.link.refusal(self.n * self.dt))):
            raise ConfigError(f"{self.role}: {why}")
        elif self.n >= self.wait_ticks and self.stopping_left is None:
            raise peer_not_heard(self.role, self.cfg)
        if self.stopping_left == 0:
            self.finished = True
        elif self.stopping_left is not None:
            self.stopping_left -= 1
