"""`teleop bench side`: what a whole tick of a side's loop costs, beside the side step alone.

Both sides run in this process, each a real `SideLoop` (simulated plant, link, MCAP log with its
writer thread), paced together at `runtime.period_s` by one `Pacer`: every period the master's
tick, then the slave's. A tick is timed from the pacer's wake-up to the end of its work (the
actuator, the link's receive and publish, the side step, the log record), on the wall clock and
on the loop thread's CPU clock. The side step alone is then timed on the same inputs. The link
is an in-process pair (``--link inproc``) or two Zenoh sessions over loopback (``--link zenoh``).

The CPU of each thread of the process over the run (from ``/proc/self/task/*/stat``) shows what
the log's writer and the link's own threads cost beside the loop.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from common.cli.helpers import add_config_arguments, print_json, resolve_config, table
from common.config import Config, with_overrides
from common.control import side as sd
from common.errors import ConfigError
from common.runtime.cpu import by_name, thread_cpu_s
from common.runtime.pacer import Pacer, ThreadPriority, apply_gc_policy, restore_gc
from common.runtime.shell import SideLog, SideLoop
from common.runtime.signals import StopFlag

MAX_JOINTS = 8          # the reference arm's joints the bench offers
WARMUP_TICKS = 200      # ticks before the timing starts (the peer heard, the ramp begun)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--ticks", type=int, default=5000, help="ticks timed per side (default 5000)")
    p.add_argument("--joints", type=int, default=1,
                   help="joints per side: the reference arm of N joints (sim/batch/arm.py; default 1)")
    p.add_argument("--link", choices=("inproc", "zenoh"), default="inproc",
                   help="in-process pair (default) or two Zenoh sessions over loopback")
    p.add_argument("--parts", action="store_true",
                   help="also time each part of a tick (actuator, link receive and publish and "
                        "the transport calls inside them, side step, record, log put); the "
                        "timers add about 1 µs a part to the tick")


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


def _open_links(cfg: Config, kind: str) -> tuple[Any, Any]:
    from transport.link import inproc_pair, open_link
    if kind == "inproc":
        pair = inproc_pair(cfg)
        return pair.master, pair.slave
    from transport.ports import free_port
    ep = f'["tcp/127.0.0.1:{free_port()}"]'
    base = ['zenoh.scouting="off"']
    m = open_link("zenoh", with_overrides(cfg, base + [f"zenoh.listen={ep}"]), "master")
    try:
        s = open_link("zenoh", with_overrides(cfg, base + [f"zenoh.connect={ep}"]), "slave")
    except BaseException:
        m.close()
        raise
    return m, s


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
# inside the link's receive and publish (reported beside them, not added to the sum)
PARTS = {"actuator_read": ("act", "read"), "actuator_truth": ("act", "truth"),
         "actuator_command": ("act", "command"), "link_receive": ("link", "receive"),
         "link_publish": ("link", "publish"), "side_step": (None, "step"),
         "record": (None, "record"), "log_put": ("log.sink", "put")}
INNER = {"transport_pull": ("link", "_pull"), "transport_send": ("link", "_send")}


class PartTimer:
    """Wraps named methods of a `SideLoop` (on the instances, for this bench only) and adds each
    call's time to its part's total for the tick."""

    def __init__(self, loop: SideLoop):
        self.us: dict[str, float] = {}
        for name, (owner, meth) in {**PARTS, **INNER}.items():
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


def bench(cfg: Config, ticks: int, link_kind: str, log_dir: Path, parts: bool = False
          ) -> dict[str, Any]:
    """Both sides' tick figures, the step alone, and the process's threads' CPU."""
    from common.control.arm import stepper
    from common.actuator import open_actuator
    from master_side.role import MASTER
    from slave_side.role import SLAVE
    roles = {"master": MASTER, "slave": SLAVE}
    pacer = Pacer(cfg.runtime.period_s, cfg.runtime.spin_us, cfg.runtime.align_ticks,
                  cfg.runtime.spin_adaptive)
    links = _open_links(cfg, link_kind)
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
    result: dict[str, Any] = {"link": link_kind, "joints": cfg.joints,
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


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.joints <= MAX_JOINTS:
        raise ConfigError(f"bench side --joints: {args.joints!r} is not in 1-{MAX_JOINTS}")
    if args.ticks < 1:
        raise ConfigError(f"bench side --ticks: {args.ticks!r} must be ≥ 1")
    cfg = resolve_config(args)
    if args.joints != 1:
        from sim.batch.arm import arm_overrides
        cfg = with_overrides(cfg, arm_overrides(args.joints))
    with tempfile.TemporaryDirectory(prefix="bench-side-") as d:
        res = bench(cfg, args.ticks, args.link, Path(d), args.parts)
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
    for r, s in res["sides"].items():
        if "parts_us" in s:
            print(f"{r}, a tick's parts, mean / p50 / p99 µs (transport_*: inside link_*): " + "; ".join(
                f"{k} {v['mean']:.1f}/{v['p50']:.1f}/{v['p99']:.1f}" for k, v in s["parts_us"].items()))
    print("threads' CPU (fraction of a core): " + ", ".join(
        f"{k} {v:.3f}" for k, v in res["threads_cpu"].items() if v >= 0.001))
    return 0
