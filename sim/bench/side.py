"""`teleop bench side`: what a whole tick of a side's loop costs, beside the floor of a bare loop.

``--link zenoh``: the two sides as two processes over Zenoh on loopback, each a real side
(`common.runtime.shell.run_side`: simulated plant, link, MCAP log with its writer thread) paced by
its own `Pacer`, as `teleop demo` runs them. A tick is timed from the pacer's wake-up to the
start of the next wait, on the loop thread's CPU clock (``tick_cpu_us``) and the wall clock
(``tick_us``), over the coupled ticks after ``WARMUP_S`` beyond the ramp. In the same invocation,
first, with the same Zenoh configuration, two processes run the floor: a bare loop of
zenoh-python alone, each period one ``put`` of the wire message's size (`transport.wire.size`),
one ``try_recv`` (its payload read when a sample is there) and one call into the crate
(`common.control.side.floor_call`), timed the same way (``floor``). Each process's share of a
core over the timed ticks (all its threads, from /proc) is ``cpu``; ``--parts`` times each call
of a side's tick in its own process.

``--link inproc`` (the default): both sides in this process, each a real `SideLoop` with an
in-process link, paced together by one `Pacer`: every period the master's tick, then the
slave's; the side step alone is then timed on the same inputs, and ``--parts`` times each call
of a tick. The CPU of each thread of the process (``/proc/self/task/*/stat``) shows what the
log's writer costs beside the loop.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from common.cli.helpers import add_config_arguments, print_json, resolve_config, table
from common.config import Config, with_overrides
from common.control import side as sd
from common.errors import ConfigError, TeleopError
from common.runtime.cpu import by_name, thread_cpu_s
from common.runtime.pacer import Pacer, ThreadPriority, apply_gc_policy, restore_gc
from common.runtime.shell import SideLog, SideLoop
from common.runtime.signals import StopFlag

MAX_JOINTS = 16         # the reference arm's joints the bench offers: a bimanual arm's side
WARMUP_TICKS = 200      # inproc: ticks before the timing starts (the peer heard, the ramp begun)
WARMUP_S = 0.3          # zenoh: seconds beyond the ramp before the timing starts
END_MARGIN_S = 0.1      # zenoh: seconds before the experiment's end not timed (`_timed_ticks`)
LINGER_S = 0.3          # the floor: ticks on after the timed ones, so the peer's all hear one
CHILD_GRACE_S = 30.0    # a child's bound beyond its own run and its wait for the peer


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--ticks", type=int, default=5000,
                   help="--link inproc: ticks timed per side (default 5000)")
    p.add_argument("--duration", type=float, default=3.0, metavar="S",
                   help="--link zenoh: experiment seconds of each case, the floor and the sides "
                        "(default 3; the ramp and %g s are not timed)" % WARMUP_S)
    p.add_argument("--joints", type=int, default=1,
                   help="joints per side, 1-%d: the reference arm of N joints (sim/batch/arm.py; "
                        "default 1)" % MAX_JOINTS)
    p.add_argument("--link", choices=("inproc", "zenoh"), default="inproc",
                   help="both sides in this process on an in-process link (default), or two "
                        "processes over Zenoh on loopback, beside the floor of a bare loop")
    p.add_argument("--parts", action="store_true",
                   help="also time each part of a tick (actuator, link receive and publish and "
                        "the transport calls inside them, the crate's tick: side step, guard and "
                        "record, log put); the timers add about 1 µs a part to the tick")
    # one process of a --link zenoh run
    p.add_argument("--child", choices=CHILDREN, help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, help=argparse.SUPPRESS)


class FollowerPacer:
    """The pacer interface a `SideLoop` needs, driven by another pacer: `wait` returns at once
    with the leader's current deadline, so two loops tick in one thread on one clock."""

    def __init__(self, leader: Pacer):
        self.leader = leader
        self.ticks = 0

    @property
    def next_ns(self) -> int:
        return self.leader.next_ns

    @property
    def index(self) -> int:
        return self.leader.index

    def start(self) -> int:
        return time.perf_counter_ns()

    def wait(self) -> int:
        self.ticks += 1
        return time.perf_counter_ns()

    def summary(self) -> dict:
        return self.leader.summary()


def _open_links(cfg: Config) -> tuple[Any, Any]:
    from transport.link import inproc_pair
    pair = inproc_pair(cfg)
    return pair.master, pair.slave


def _pct(a: np.ndarray) -> dict[str, float]:
    return {"p50": round(float(np.percentile(a, 50)), 1), "p99": round(float(np.percentile(a, 99)), 1),
            "max": round(float(a.max()), 1)}


def step_alone_us(p: sd.SideParams, inputs: list[tuple], repeats: int = 3,
                  step: Any = sd.side_step) -> np.ndarray:
    """µs of each `step` call (the loop's: `side_step` at one joint, an arm's stepper beyond)
    over the recorded (state, x1, x2, remote, age, missed)."""
    clock = time.perf_counter_ns
    out = np.empty(len(inputs) * repeats)
    i = 0
    for _ in range(repeats):
        for s, x1, x2, r, age, missed in inputs:
            t0 = clock()
            step(p, s, x1, x2, r, age, missed)
            out[i] = (clock() - t0) / 1e3
            i += 1
    return out


# part of a tick -> (object attribute of the loop, method name); the transport's own calls are
# inside the link's receive and publish (reported beside them, not added to the sum).
# side_step is the crate's tick (`SideLoop.core_step`: the step, the guard, the record's values
# and the message's bytes in one call), link_publish then the send of those bytes; a side the
# crate has no step for times its Python step and the link's publish instead
PARTS = {"actuator_read": ("act", "read"), "actuator_truth": ("act", "truth"),
         "actuator_command": ("act", "command"), "link_receive": ("link", "receive"),
         "link_publish": ("link", "send_encoded"), "side_step": (None, "core_step"),
         "log_put": ("log.sink", "put")}
WITHOUT_CORE = {"side_step": (None, "step"), "link_publish": ("link", "publish")}
INNER = {"transport_pull": ("link", "_pull"), "transport_send": ("link", "_send")}


class PartTimer:
    """Wraps named methods of a `SideLoop` (on the instances, for this bench only) and adds each
    call's time to its part's total for the tick."""

    def __init__(self, loop: SideLoop):
        self.us: dict[str, float] = {}
        parts = {**PARTS, **(WITHOUT_CORE if loop.core is None else {}), **INNER}
        for name, (owner, meth) in parts.items():
            obj = loop
            for a in (owner.split(".") if owner else []):
                obj = getattr(obj, a)
            if hasattr(obj, meth):
                self.us[name] = 0.0
                setattr(obj, meth, self._timed(name, getattr(obj, meth)))

    def _timed(self, name: str, fn: Any) -> Any:
        clock, us = time.perf_counter_ns, self.us

        def timed(*a: Any, **k: Any) -> Any:
            t0 = clock()
            try:
                return fn(*a, **k)
            finally:
                us[name] += (clock() - t0) / 1e3
        return timed

    def take(self) -> dict[str, float]:
        got = dict(self.us)
        for k in self.us:
            self.us[k] = 0.0
        return got


def bench(cfg: Config, ticks: int, log_dir: Path, parts: bool = False) -> dict[str, Any]:
    """Both sides in this thread on an in-process link: their tick figures, the step alone,
    and the process's threads' CPU."""
    from common.control.arm import stepper
    from common.actuator import open_actuator
    from master_side.role import MASTER
    from slave_side.role import SLAVE
    roles = {"master": MASTER, "slave": SLAVE}
    pacer = Pacer(cfg.runtime.period_s, cfg.runtime.spin_us, cfg.runtime.align_ticks,
                  cfg.runtime.spin_adaptive)
    links = _open_links(cfg)
    logs: dict[str, SideLog] = {}
    loops: dict[str, SideLoop] = {}
    states: dict[str, sd.SideState] = {}
    try:
        for (name, role), link in zip(roles.items(), links):
            st = stepper(cfg, role)
            act = open_actuator("sim", cfg, name)
            act.enable()
            logs[name] = SideLog(cfg, name, log_dir / f"{name}.mcap")
            logs[name].sink.gate(pacer)
            loops[name] = SideLoop(name, cfg, st, act, link, logs[name], FollowerPacer(pacer),
                                   ThreadPriority(0, ()), StopFlag())
            fb = act.read()
            states[name] = st.init(st.params, fb.position, fb.velocity)
        timers = {r: PartTimer(loop) for r, loop in loops.items()} if parts else {}
        part_us: dict[str, list] = {r: [] for r in timers}
        wall = {r: np.empty(ticks) for r in roles}
        cpu = {r: np.empty(ticks) for r in roles}
        inputs: dict[str, list] = {r: [] for r in roles}
        clock, tclock = time.perf_counter_ns, time.thread_time_ns
        apply_gc_policy(cfg.runtime.gc)
        pacer.start()
        cpu0 = thread_cpu_s()
        t_run = 0
        for k in range(WARMUP_TICKS + ticks):
            if k == WARMUP_TICKS:
                cpu0, t_run = thread_cpu_s(), clock()
            pacer.wait()
            for r, loop in loops.items():
                if k >= WARMUP_TICKS and len(inputs[r]) < 2000:
                    fb = loop.act.read()
                    inputs[r].append((states[r], fb.position, fb.velocity))
                if r in timers:
                    timers[r].take()
                t0, c0 = clock(), tclock()
                states[r] = loop.tick(states[r])
                if k >= WARMUP_TICKS:
                    wall[r][k - WARMUP_TICKS] = (clock() - t0) / 1e3
                    cpu[r][k - WARMUP_TICKS] = (tclock() - c0) / 1e3
                    if r in timers:
                        part_us[r].append(timers[r].take())
        elapsed_s = (clock() - t_run) * 1e-9
        cpu1 = thread_cpu_s()
    finally:
        restore_gc()
        for r, lg in logs.items():
            lg.close({"role": r})
        for ln in links:
            ln.close()
    threads = by_name(cpu0, cpu1, elapsed_s)
    result: dict[str, Any] = {"link": "inproc", "joints": cfg.joints,
                              "period_us": cfg.runtime.period_s * 1e6,
                              "ticks": ticks, "sides": {}}
    for r, loop in loops.items():
        # the step alone, on the states the loop had (remote sample: the link's newest)
        rx = loop.link.newest()
        step_inputs = [(s, x1, x2, rx.packet if rx else None, rx.age_s if rx else None, 0)
                       for s, x1, x2 in inputs[r]]
        result["sides"][r] = {"tick_us": _pct(wall[r]), "tick_cpu_us": _pct(cpu[r]),
                              "side_step_us": _pct(step_alone_us(loop.p, step_inputs,
                                                                 step=loop.step))}
        if r in part_us:
            result["sides"][r]["parts_us"] = part_figures(part_us[r], wall[r])
    result["threads_cpu"] = {k: round(v, 4) for k, v in threads.items()}
    result["process_cpu"] = round(sum(threads.values()), 4)
    result["loop"] = pacer.summary()
    return result


def part_figures(per_tick: list[dict[str, float]], tick_us: np.ndarray) -> dict[str, dict]:
    """Each part's µs a tick (mean, p50, p99), and "other": the tick less its parts."""
    names = list(per_tick[0]) if per_tick else []
    a = {n: np.array([t[n] for t in per_tick]) for n in names}
    other = tick_us - sum(a[n] for n in names if n not in INNER)
    out = {n: {"mean": round(float(v.mean()), 1), **_pct(v)} for n, v in {**a, "other": other}.items()}
    for d in out.values():
        d.pop("max")
    return out


# -- two processes over Zenoh -------------------------------------------------------------------

CHILDREN = ("master", "slave", "floor-master", "floor-slave")


class TimedPacer(Pacer):
    """A `Pacer` that reads the loop thread's CPU clock and the wall clock where each wait
    starts and ends: a tick is its wake-up to its next wait (what `Pacer.compute` times on the
    wall clock). The ticks of deadlines `skip` + 1 … `skip` + `size` are kept (those of missed
    deadlines are not there), in arrays made once; each of the process's threads' CPU (/proc) is
    read where they start and end, inside a wait."""

    def __init__(self, cfg: Config, skip: int, size: int):
        rt = cfg.runtime
        super().__init__(rt.period_s, rt.spin_us, rt.align_ticks, rt.spin_adaptive)
        self.skip, self.size = skip, size
        self.cpu_ns = np.zeros(size, dtype=np.int64)
        self.wall_ns = np.zeros(size, dtype=np.int64)
        self.timed = 0                       # ticks kept
        self.marks: list[tuple[int, dict]] = []
        self._timing = False
        self._c0 = self._w0 = 0

    def wait(self) -> int:
        c, w = time.thread_time_ns(), time.perf_counter_ns()
        if self._timing:
            self.cpu_ns[self.timed] = c - self._c0
            self.wall_ns[self.timed] = w - self._w0
            self.timed += 1
            if self.timed == self.size or self.index - self.skip >= self.size:
                self._timing = False
                self.marks.append((time.perf_counter_ns(), thread_cpu_s(exact=True)))
        elif not self.marks and self.ticks and self.index >= self.skip:
            self._timing = True              # from the coming tick on
            self.marks.append((time.perf_counter_ns(), thread_cpu_s(exact=True)))
        now = super().wait()
        self._w0, self._c0 = now, time.thread_time_ns()
        return now

    def figures(self) -> dict[str, Any]:
        """The timed ticks' CPU and wall µs (p50, p99, max), and the process's share of a core
        over them, in all and per thread name."""
        n = self.timed
        if n == 0:
            raise TeleopError("bench side: no tick was timed (the run ended in its warm-up)")
        out: dict[str, Any] = {"ticks": n, "tick_cpu_us": _pct(self.cpu_ns[:n] / 1e3),
                               "tick_us": _pct(self.wall_ns[:n] / 1e3),
                               "overruns": self.overruns}
        if len(self.marks) == 2:
            (t0, a), (t1, b) = self.marks
            th = by_name(a, b, (t1 - t0) * 1e-9)
            out["cpu"] = round(sum(th.values()), 4)
            out["threads_cpu"] = {k: round(v, 4) for k, v in th.items() if v >= 0.0005}
        return out


def _skip_ticks(cfg: Config) -> int:
    """Ticks not timed: the ramp and WARMUP_S (the waiting ticks come on top, untimed too)."""
    return int(round((cfg.runtime.ramp_s + WARMUP_S) / cfg.runtime.period_s))


def _timed_ticks(cfg: Config, duration_s: float) -> int:
    """Deadlines timed: the experiment's less the skipped and END_MARGIN_S (a side ends as soon
    as its peer does, which may have started its experiment clock a few ticks earlier)."""
    return int(round((duration_s - END_MARGIN_S) / cfg.runtime.period_s)) - _skip_ticks(cfg)


def _child_config(args: argparse.Namespace) -> Config:
    """A child's config: the invocation's, as the reference arm on simulated plants, on its
    end of the port."""
    from sim.batch.arm import arm_overrides
    ep = f'["tcp/127.0.0.1:{args.port}"]'
    end = "listen" if args.child.endswith("master") else "connect"
    return resolve_config(args, after=[*arm_overrides(args.joints), 'actuator.kind="sim"',
                                       'zenoh.scouting="off"',
                                       f"zenoh.{end}={ep}", f"runtime.duration_s={args.duration}"])


def side_child(args: argparse.Namespace) -> dict[str, Any]:
    """One side, as `teleop master`/`teleop slave` runs it, its loop's ticks timed."""
    from common.runtime.shell import run_side
    from master_side.role import MASTER
    from slave_side.role import SLAVE
    from transport.link import open_link
    cfg = _child_config(args)
    role = MASTER if args.child == "master" else SLAVE
    pacer = TimedPacer(cfg, _skip_ticks(cfg), _timed_ticks(cfg, args.duration))
    parts: list[dict[str, float]] = []

    def time_parts(loop: SideLoop) -> None:
        timer, tick = PartTimer(loop), loop.tick

        def timed(state: Any) -> Any:
            timer.take()
            state = tick(state)
            if pacer._timing:            # a timed tick: one entry each, in order
                parts.append(timer.take())
            return state
        loop.tick = timed           # type: ignore[method-assign]

    with tempfile.TemporaryDirectory(prefix="bench-side-") as d:
        summary = run_side(role, cfg, lambda c, r: open_link("zenoh", c, r),
                           log_file=str(Path(d) / f"{role.name}.mcap"), quiet=True,
                           status="never", pacer=pacer, on_loop=time_parts if args.parts else None)
    if summary.get("error"):
        raise TeleopError(summary["error"])
    out = {**pacer.figures(), "stop_reason": summary.get("stop_reason", ""),
           "log_dropped": summary.get("log_dropped", 0)}
    if parts:
        n = min(len(parts), out["ticks"])
        out["parts_us"] = part_figures(parts[:n], pacer.wall_ns[:n] / 1e3)
    return out


def floor_child(args: argparse.Namespace) -> dict[str, Any]:
    """The bare loop: zenoh-python alone on the side's Zenoh configuration, each period one put
    of a message's size, one try_recv and one call into the crate; the same process set-up
    (real-time priority, memory, collector) and the same timing as a side."""
    import zenoh

    from common.runtime.pacer import configure_process
    from transport import wire
    from transport.keys import peer_role, state_key
    from transport.zenoh_link import ZENOH_THREAD_PREFIXES, use_runtime, zenoh_config
    cfg = _child_config(args)
    rt, z = cfg.runtime, cfg.zenoh
    role = args.child.removeprefix("floor-")
    use_runtime(z.runtime)
    session = zenoh.open(zenoh_config(z))
    try:
        pub = session.declare_publisher(state_key(cfg.link.session, role), express=True,
                                        priority=zenoh.Priority.REAL_TIME,
                                        congestion_control=zenoh.CongestionControl.DROP)
        sub = session.declare_subscriber(state_key(cfg.link.session, peer_role(role)),
                                         zenoh.handlers.RingChannel(z.receive_ring))
        payload = bytes(wire.size(cfg.joints))
        deadline = time.monotonic() + rt.wait_for_peer_s
        while sub.try_recv() is None:       # the other one heard: both then tick
            if time.monotonic() > deadline:
                raise TeleopError(f"bench side: the floor's {role} did not hear its peer within "
                                  f"runtime.wait_for_peer_s = {rt.wait_for_peer_s:g} s")
            pub.put(payload)
            time.sleep(0.01)
        configure_process(rt.rt_priority, rt.cpu, rt.lock_memory, rt.switch_interval_s)
        ThreadPriority(z.rt_priority, ZENOH_THREAD_PREFIXES).apply()
        skip, size = _skip_ticks(cfg), _timed_ticks(cfg, args.duration)
        pacer = TimedPacer(cfg, skip, size)
        put, try_recv, call = pub.put, sub.try_recv, sd.floor_call
        apply_gc_policy(rt.gc)
        pacer.start()
        received = 0
        try:
            for k in range(skip + size + int(round(LINGER_S / rt.period_s))):
                pacer.wait()
                put(payload)
                sample = try_recv()
                if sample is not None:
                    sample.payload.to_bytes()
                    received += 1
                call(1.0, float(k))
            pacer.wait()
        finally:
            restore_gc()
        return {**pacer.figures(), "bytes": len(payload), "received": received}
    finally:
        session.close()


def _spawn(args: argparse.Namespace, child: str, port: int, env: dict[str, str], out: Any,
           err: Any) -> subprocess.Popen:
    argv = [sys.executable, "-m", "sim.bench.side", "--child", child, "--port", str(port),
            "--duration", repr(args.duration), "--joints", str(args.joints),
            *(["--parts"] if args.parts else []),
            *sum((["--config", f] for f in args.config), []),
            *sum((["--set", o] for o in args.overrides), [])]
    return subprocess.Popen(argv, stdout=out, stderr=err, text=True, stdin=subprocess.DEVNULL,
                            env=env, start_new_session=True)


def _last_line(f: Any, default: str) -> str:
    f.seek(0)
    return (f.read().strip().splitlines() or [default])[-1]


def _pair(args: argparse.Namespace, cfg: Config, kind: str) -> dict[str, dict]:
    """Run the two processes of `kind` ("floor" or "side") to their end; each one's figures.
    One that fails ends the other at once (it would wait for its peer for
    runtime.wait_for_peer_s); both are bounded by that wait, the run and CHILD_GRACE_S."""
    from sim.commands.demo import pair_env
    from transport.ports import free_port
    port, env = free_port(), pair_env(cfg)
    names = ("floor-master", "floor-slave") if kind == "floor" else ("master", "slave")
    bound = cfg.runtime.wait_for_peer_s + args.duration + cfg.runtime.linger_s + CHILD_GRACE_S
    t_end = time.monotonic() + bound
    with tempfile.TemporaryDirectory(prefix="bench-side-") as d:
        files = {n: (open(Path(d) / f"{n}.out", "w+"), open(Path(d) / f"{n}.err", "w+"))
                 for n in names}
        procs: dict[str, subprocess.Popen] = {}
        try:
            for n in names:
                procs[n] = _spawn(args, n, port, env, *files[n])
            while True:
                codes = {n: p.poll() for n, p in procs.items()}
                failed = next((n for n, c in codes.items() if c not in (None, 0)), None)
                if failed:
                    raise TeleopError(f"bench side: the {failed} process failed (exit "
                                      f"{codes[failed]}): {_last_line(files[failed][1], 'no output')}")
                if all(c == 0 for c in codes.values()):
                    break
                if time.monotonic() > t_end:
                    raise TeleopError(f"bench side: the {kind} processes did not end within "
                                      f"{bound:.0f} s")
                time.sleep(0.1)
            return {n.removeprefix("floor-"): json.loads(_last_line(files[n][0], "{}"))
                    for n in names}
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.wait()
            for f in (f for pair in files.values() for f in pair):
                f.close()


def pair_bench(args: argparse.Namespace, cfg: Config) -> dict[str, Any]:
    """The floor, then the two sides, each pair of processes on a port of its own."""
    floor = _pair(args, cfg, "floor")
    sides = _pair(args, cfg, "side")
    pooled = np.array([f["tick_cpu_us"]["p50"] for f in floor.values()])
    shares = [f["cpu"] for f in floor.values() if "cpu" in f]
    fl = {"tick_cpu_us": {"p50": round(float(np.median(pooled)), 1),
                          "p99": max(f["tick_cpu_us"]["p99"] for f in floor.values())},
          "cpu": round(float(np.mean(shares)), 4) if shares else None,
          "bytes": floor["master"]["bytes"], "processes": floor}
    for s in sides.values():
        s["over_floor_us"] = round(s["tick_cpu_us"]["p50"] - fl["tick_cpu_us"]["p50"], 1)
    return {"link": "zenoh", "joints": cfg.joints, "period_us": cfg.runtime.period_s * 1e6,
            "duration_s": args.duration, "floor": fl, "sides": sides}


def _child(args: argparse.Namespace) -> int:
    res = floor_child(args) if args.child.startswith("floor-") else side_child(args)
    print(json.dumps({**res, "pid": os.getpid()}), flush=True)
    return 0


def _check(args: argparse.Namespace, cfg: Config) -> None:
    if args.link == "inproc":
        if args.ticks < 1:
            raise ConfigError(f"bench side --ticks: {args.ticks!r} must be ≥ 1")
        return
    least = cfg.runtime.ramp_s + WARMUP_S + END_MARGIN_S + 100 * cfg.runtime.period_s
    if not args.duration >= least:
        raise ConfigError(f"bench side --duration: {args.duration!r} s leaves no ticks to time: "
                          f"give at least {least:g} s (runtime.ramp_s, {WARMUP_S:g} s after it and "
                          f"the last {END_MARGIN_S:g} s are not timed; then 100 ticks)")


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.joints <= MAX_JOINTS:
        raise ConfigError(f"bench side --joints: {args.joints!r} is not in 1-{MAX_JOINTS}")
    if args.child:
        return _child(args)
    cfg = resolve_config(args)
    if args.joints != 1:
        from sim.batch.arm import arm_overrides
        cfg = with_overrides(cfg, arm_overrides(args.joints))
    _check(args, cfg)
    if args.link == "zenoh":
        res = pair_bench(args, cfg)
        if args.json:
            print_json(res)
        else:
            print_pair(res)
        return 0
    with tempfile.TemporaryDirectory(prefix="bench-side-") as d:
        res = bench(cfg, args.ticks, Path(d), args.parts)
    if args.json:
        print_json(res)
        return 0
    print(f"side tick at {1e6 / res['period_us']:.0f} Hz, {res['ticks']} ticks per side, "
          f"link {res['link']}, {res['joints']} joint(s), pid {os.getpid()}")
    rows = []
    for r, s in res["sides"].items():
        rows.append([r, *(f"{s[k]['p50']:.1f} / {s[k]['p99']:.1f}"
                          for k in ("tick_us", "tick_cpu_us", "side_step_us"))])
    print(table(rows, ["side", "tick p50/p99 (µs)", "tick CPU p50/p99 (µs)", "side step p50/p99 (µs)"]))
    print_parts(res["sides"])
    print("threads' CPU (fraction of a core): " + ", ".join(
        f"{k} {v:.3f}" for k, v in res["threads_cpu"].items() if v >= 0.001))
    return 0


def print_pair(res: dict[str, Any]) -> None:
    fl = res["floor"]
    print(f"side tick at {1e6 / res['period_us']:.0f} Hz over Zenoh, two processes, "
          f"{res['joints']} joint(s), {res['duration_s']:g} s a case; the floor: a bare loop of "
          f"a {fl['bytes']}-byte put, a try_recv and a call into the crate")
    rows = [["floor", f"{fl['tick_cpu_us']['p50']:.1f} / {fl['tick_cpu_us']['p99']:.1f}", "",
             f"{fl['cpu']:.3f}" if fl["cpu"] is not None else "-", ""]]
    for r, s in res["sides"].items():
        rows.append([r, f"{s['tick_cpu_us']['p50']:.1f} / {s['tick_cpu_us']['p99']:.1f}",
                     f"{s['tick_us']['p50']:.1f} / {s['tick_us']['p99']:.1f}",
                     f"{s['cpu']:.3f}" if "cpu" in s else "-", f"{s['over_floor_us']:+.1f}"])
    print(table(rows, ["loop", "tick CPU p50/p99 (µs)", "tick p50/p99 (µs)", "cores",
                       "CPU p50 over the floor (µs)"]))
    print_parts(res["sides"])


def print_parts(sides: dict[str, dict]) -> None:
    for r, s in sides.items():
        if "parts_us" in s:
            print(f"{r}, a tick's parts, mean / p50 / p99 µs (transport_*: inside link_*): " + "; ".join(
                f"{k} {v['mean']:.1f}/{v['p50']:.1f}/{v['p99']:.1f}" for k, v in s["parts_us"].items()))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.bench.side")
    add_arguments(p)
    try:
        return run(p.parse_args(argv))
    except TeleopError as err:          # one line, as teleop says it; the parent shows it
        print(f"teleop: error: {err}", file=sys.stderr)
        return 2


# a child of `--link zenoh` (`--child`) starts as `python -m sim.bench.side`: the module alone
# starts faster than `teleop` (which imports every command); users run `teleop bench side`
if __name__ == "__main__":
    sys.exit(main())
