"""The thin I/O shell around `side_step`: one process, one side, one actuator, one link, one log.

Every tick: read the actuator, take the newest remote state from the link, run the pure
`side_step`, command the actuator, publish own state, hand a record to the MCAP sink. Nothing in
the loop prints, formats text, waits on the network or touches the disk.

Start: the side ticks in WAITING (safe behaviour) until it hears the other side, then the
coupling ramps in and the experiment clock starts. Stop: at the end of `runtime.duration_s` of
experiment time, on SIGINT/SIGTERM, or when the other side announces that it stops; the actuator
is disabled and the log closed on every path, including an exception.
"""

from __future__ import annotations

import json
import math
import os
import platform
import signal
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.control import side as sd
from common.actuator import open_actuator
from common.control.coupling import resolve_mode
from common.cli.helpers import jsonable
from common.config import Config, to_dict, to_toml
from common.errors import ConfigError, LinkTimeout, TeleopError
from common.runtime.pacer import Pacer, ThreadPriority, apply_gc_policy, configure_process, restore_gc
from common.log.mcaplog import EVENT_FIELDS, TICK_FIELDS, McapSink
from common.runtime.signals import closing, exit_path

from common.packet import FLAG_REMOTE_TIMEOUT, FLAG_SAFE, FLAG_STOPPING, tick_flags

def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    """A nested dict as one level of dotted keys, e.g. ``{"a": {"b": 1}}`` → ``{"a.b": 1}``."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def numeric_stats(d: dict) -> dict[str, Any]:
    """Nested statistics as flat numeric fields (what Foxglove's plot panel reads): booleans as
    0/1, non-finite numbers as null, strings and other values left out."""
    out: dict[str, Any] = {}
    for k, v in flatten(d).items():
        if isinstance(v, bool):
            out[k] = int(v)
        elif isinstance(v, (int, float)):
            out[k] = v if math.isfinite(v) else None
    return out


class StatsChannel:
    """A statistics topic whose JSON Schema is the flattened keys of its first message."""

    def __init__(self, sink: McapSink, topic: str, schema: str):
        self.sink, self.topic, self.schema, self.cid = sink, topic, schema, None

    def put(self, t_ns: int, stats: dict) -> None:
        rec = numeric_stats(stats)
        if self.cid is None:
            self.cid = self.sink.channel(self.topic, self.schema,
                                         {k: "number" for k in rec})
        self.sink.put(self.cid, t_ns, rec)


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


@dataclass
class StopFlag:
    """Set by SIGINT/SIGTERM; the loop checks it every tick.

    A plain attribute, no lock: the signal handler sets it, and a handler can interrupt itself
    (a repeated signal), so it must not take a lock (threading.Event.set() does, and deadlocks
    when re-entered)."""
    reason: str = ""
    _set: bool = False

    def set(self, reason: str) -> None:
        if not self._set:
            self.reason = reason
            self._set = True

    def __bool__(self) -> bool:
        return self._set


ESCALATE_AFTER_S = 1.0


def install_signal_handlers(stop: StopFlag) -> None:
    """The first SIGINT/SIGTERM sets `stop` (the loop ends, then the actuator is disabled); a
    second one, at least `ESCALATE_AFTER_S` later, raises SystemExit in the main thread, so a
    process stuck outside the loop still unwinds through run_side's `finally` and disables its
    motor. A repeat within that time is the same request delivered twice (`timeout` signals its
    child and then its whole process group; Ctrl-C reaches every process of the terminal's group)
    and is ignored. It raises once at most, and never inside an exit path (`common.runtime.signals`:
    run_side's `finally`, an actuator's close), which runs whole: the disable and the log."""
    first = [0.0]
    raised = [False]

    def handler(signum: int, frame: Any) -> None:
        now = time.monotonic()
        if stop:
            if now - first[0] >= ESCALATE_AFTER_S and not raised[0] and not closing():
                raised[0] = True
                raise SystemExit(128 + signum)
            return
        first[0] = now
        stop.set(signal.Signals(signum).name)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


def log_path(cfg: Config, role: str, path: str | None) -> Path:
    if path:
        return Path(path)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(cfg.runtime.log_dir) / f"{role}-{cfg.link.session}-{stamp}.mcap"


def run_side(role: str, cfg: Config, log_file: str | None = None, link_kind: str = "zenoh",
             stop: StopFlag | None = None, quiet: bool = False) -> dict[str, Any]:
    """Run one side until its experiment ends or it is stopped; returns the summary."""
    from transport.link import open_link

    stop = stop if stop is not None else StopFlag()
    rt = cfg.runtime
    p = sd.side_params(cfg, role)
    path = log_path(cfg, role, log_file)
    say = (lambda msg: None) if quiet else (lambda msg: print(f"{role}: {msg}", file=sys.stderr, flush=True))
    meta = {
        "run": {"role": role, "session": cfg.link.session, "host": socket.gethostname(),
                "boot_id": _boot_id(), "pid": str(os.getpid()), "actuator": cfg.actuator.kind,
                "estimator": cfg.estimator.kind, "delay_mode": resolve_mode(cfg, networked=True),
                "period_s": str(rt.period_s)},
        "versions": versions(),
        "config": {k: json.dumps(v) for k, v in flatten(to_dict(cfg)).items()},
    }
    events: list[tuple[float, str, str]] = []
    summary: dict[str, Any] = {"role": role, "log": str(path)}
    sink = McapSink(path, metadata=meta, flush_interval_s=rt.log_flush_interval_s,
                    queue_size=rt.log_queue)
    sink.attachment("config.toml", "application/toml", to_toml(cfg).encode())
    sink.attachment("config.json", "application/json", json.dumps(to_dict(cfg)).encode())
    tick_ch = sink.channel(f"/{role}/tick", "teleop.Tick", TICK_FIELDS)
    ev_ch = sink.channel(f"/{role}/events", "teleop.Event", EVENT_FIELDS)
    link_ch = StatsChannel(sink, f"/{role}/link", "teleop.LinkStats")
    loop_ch = StatsChannel(sink, f"/{role}/loop", "teleop.LoopStats")

    def event(kind: str, detail: str = "", t_s: float = math.nan) -> None:
        events.append((t_s, kind, detail))
        sink.put(ev_ch, time.monotonic_ns(), {"t_s": t_s, "kind": kind, "detail": detail})

    pacer = Pacer(rt.period_s, rt.spin_us, rt.align_ticks)
    act = None
    link = None
    try:
        link = open_link(link_kind, cfg, role)      # first: a key error opens no motor
        act = open_actuator(cfg.actuator.kind, cfg, role)
        setup = configure_process(rt.rt_priority, rt.cpu, rt.lock_memory, rt.switch_interval_s)
        setup.warnings[:0] = link.warnings
        io_prio = ThreadPriority(cfg.zenoh.rt_priority if link_kind == "zenoh" else 0)
        if io_prio.apply():
            setup.applied.append(f"zenoh threads at SCHED_FIFO {cfg.zenoh.rt_priority}")
        if io_prio.warning:
            setup.warnings.append(io_prio.warning)
        for w in setup.warnings:
            say(f"warning: {w}")
            event("warning", w)
        event("start", "; ".join(setup.applied) or "no real-time settings applied")
        act.enable()
        fb = act.read()
        state = sd.side_init(p, fb.position, fb.velocity)
        apply_gc_policy(rt.gc)
        summary.update(_loop(role, cfg, p, act, link, sink, tick_ch, link_ch, loop_ch, pacer, io_prio,
                             state, stop, event))
    except TeleopError as err:
        event("error", str(err))
        summary["error"] = str(err)
        raise
    finally:
        with exit_path():
            restore_gc()
            if act is not None:
                try:
                    act.close()
                    event("disabled", f"actuator {act.name} disabled")
                    summary["actuator_disabled"] = True
                except Exception as err:  # the disable path must not hide the first error
                    event("error", f"actuator close: {err}")
                    summary["actuator_disabled"] = False
                status = getattr(act, "status", None)
                if status is not None:      # CAN drivers: counters, fault, cycle time
                    summary["actuator"] = status()
            if link is not None:
                summary["link"] = link.stats()
                link_ch.put(time.monotonic_ns(), summary["link"])
                link.close()
            summary["loop"] = pacer.summary()
            summary["events"] = [{"t_s": t, "kind": k, "detail": d} for t, k, d in events]
            summary["log_dropped"] = sink.dropped
            sink.metadata("summary", {"json": json.dumps(jsonable(summary))})
            sink.close()
    return summary


def _loop(role, cfg, p, act, link, sink, tick_ch, link_ch, loop_ch, pacer, io_prio, state, stop, event
          ) -> dict[str, Any]:
    from transport.playout import Playout, playout_params
    rt = cfg.runtime
    dt = rt.period_s
    duration_ticks = int(round(rt.duration_s / dt)) if rt.duration_s > 0 else -1
    wait_ticks = int(round(rt.wait_for_peer_s / dt))
    linger_ticks = int(round(rt.linger_s / dt))
    stats_every = max(1, int(round(1.0 / dt)))
    start_exp = getattr(act, "start_experiment", None)
    exp_tick = -1                 # loop deadlines of experiment time; -1 until first coupled
    last_tick = -1
    stopping_left = -1            # ticks left to publish the stop flag
    n = 0
    reason = ""
    put = sink.put
    mono = time.monotonic_ns
    playout = Playout(playout_params(cfg))
    newest_seq = -1
    peer_epoch = 0
    warned_io = bool(io_prio.warning)     # said at start already
    pacer.start()
    while True:
        t_start = pacer.wait()
        # the tick's record is stamped with its deadline: the time the states it holds belong
        # to (a stall between here and the put must not shift them on the time axis)
        deadline_ns = pacer.next_ns
        if stop and stopping_left < 0:
            reason = f"signal {stop.reason}"
            stopping_left = linger_ticks
        tick = pacer.index
        missed = tick - last_tick - 1 if last_tick >= 0 else 0
        last_tick = tick
        if missed > 0:
            act.skipped(missed)
            if exp_tick >= 0:
                exp_tick += missed     # experiment time is wall time, as the plant's is
        fb = act.read()
        truth = act.truth()
        arrivals = link.drain()
        if arrivals and arrivals[-1].epoch != peer_epoch:
            if peer_epoch:      # the other side is a new process: pair with it from scratch
                playout = Playout(playout_params(cfg))
                state = sd.peer_restarted(p, state, fb.position)
                event("peer restarted", f"epoch {arrivals[-1].epoch:#018x}",
                      exp_tick * dt if exp_tick >= 0 else math.nan)
            peer_epoch = arrivals[-1].epoch
        rx = playout.step(tick, mono(), arrivals)
        if arrivals:
            newest_seq = arrivals[-1].seq
        if rx is not None:
            remote, age = rx.packet, rx.age_s
            if rx.flags & FLAG_STOPPING and stopping_left != 0 and exp_tick >= 0:
                # the other side ends (or has seen our stop flag and ends): end now, so its
                # silence during our linger is not taken for a lost link
                if stopping_left < 0:
                    reason = "the other side stopped"
                stopping_left = 0
        else:
            remote, age = None, None
        state, out = sd.side_step(p, state, fb.position, fb.velocity, remote, age, missed)
        act.command(out.u)
        flags = 0 if state.phase in (sd.RAMP, sd.COUPLED) else FLAG_SAFE
        if state.phase == sd.SAFE:
            flags |= FLAG_REMOTE_TIMEOUT
        if stopping_left >= 0:
            flags |= FLAG_STOPPING
        tx_seq = link.publish(out.packet, flags | tick_flags(tick))
        if out.event:
            if out.event == 1 and exp_tick < 0:
                exp_tick = 0
                if start_exp is not None:
                    start_exp()
            event(sd.PHASES[state.phase], sd.EVENTS[out.event] + (link.loss_cause() if out.event == 3 else ""),
                  exp_tick * dt if exp_tick >= 0 else math.nan)
        o = out.est
        rec = {
            "t_s": exp_tick * dt if exp_tick >= 0 else -1.0, "seq": n, "missed": missed,
            "tx_seq": tx_seq,
            "x1": fb.position, "x2": fb.velocity,
            "x_true": truth["x"] if truth else math.nan, "v_true": truth["v"] if truth else math.nan,
            "f_ext_true": truth["f_ext"] if truth else math.nan,
            "x_h": truth.get("x_h", math.nan) if truth else math.nan,
            "u": out.u, "u_raw": out.u_raw, "u_f": o.u_f, "t_hat": o.t_hat, "u_c": o.u_c,
            "sigma": o.sigma, "phi_hat": o.phi_hat, "psi_hat": o.psi_hat, "chi": o.chi,
            "remote_x1": remote.x1 if remote else math.nan,
            "remote_x2": remote.x2 if remote else math.nan,
            "remote_uf": remote.u_f if remote else math.nan,
            "remote_a0": remote.a0 if remote else math.nan,
            "remote_a1": remote.a1 if remote else math.nan,
            "remote_a2": remote.a2 if remote else math.nan,
            "remote_seq": rx.seq if rx else -1, "remote_age_s": age if age is not None else math.nan,
            "newest_seq": newest_seq, "playout_late": playout.late, "playout_behind": playout.behind,
            "gain": state.gain, "safe": state.phase,
            "energy_in": out.diag[0], "energy_out": out.diag[1], "dissipated": out.diag[2],
            "compute_us": (time.perf_counter_ns() - t_start) / 1e3,
            "lateness_us": (t_start - deadline_ns) / 1e3,
        }
        put(tick_ch, deadline_ns, rec)
        if n % stats_every == stats_every - 1:
            # counters only: the delay percentiles cost milliseconds here (a stall every
            # second, measured); each tick's record has its remote age, the end of run the rest
            loop_ch.put(mono(), pacer.summary())
            link_ch.put(mono(), link.stats(delays=False))
            # zenoh starts its receive and send threads once the peer connects
            if io_prio.apply():
                event("realtime", f"{len(io_prio.done)} zenoh threads at SCHED_FIFO {io_prio.priority}")
            elif io_prio.warning and not warned_io:
                warned_io = True
                event("warning", io_prio.warning)
        n += 1
        if exp_tick >= 0:
            exp_tick += 1
            if stopping_left < 0 and exp_tick >= duration_ticks >= 0:
                reason = "experiment done"
                stopping_left = linger_ticks
        elif stopping_left < 0 and n % stats_every == 0 and (why := link.refusal(n * dt)):
            raise ConfigError(f"{role}: {why}")
        elif n >= wait_ticks and stopping_left < 0:
            raise LinkTimeout(f"{role}: the other side (session {cfg.link.session!r}) was not heard "
                              f"within runtime.wait_for_peer_s = {rt.wait_for_peer_s} s; check that "
                              f"it runs and the zenoh endpoints (listen {list(cfg.zenoh.listen)}, "
                              f"connect {list(cfg.zenoh.connect)})")
        if stopping_left >= 0:
            if stopping_left == 0:
                break
            stopping_left -= 1
    event("stop", reason, exp_tick * dt if exp_tick >= 0 else math.nan)
    done = max(exp_tick, 0) if duration_ticks < 0 else min(max(exp_tick, 0), duration_ticks)
    return {"stop_reason": reason, "ticks": n, "experiment_s": done * dt,
            "playout": {"mode": cfg.link.playout, "late_ticks": playout.late,
                        "invalid_messages": playout.invalid}}
