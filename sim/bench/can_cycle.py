"""`teleop bench can`: CAN cycle time, command → reply, through the real driver and a simulated
drive: over `virtual` (drive in a thread of this process) and over `udp_multicast` (drive in a
subprocess). Paced at --period-s; the latency of one cycle is the reply's receive stamp (taken
by the driver's bus thread) minus the time just before `command()`. A cycle whose reply has not
arrived by the next tick counts as late. The simulated drive's own reply latency is
--sim-latency-s (default 0, so the figures are the bus and thread cost alone).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

from common.actuator import open_actuator
from common.config import load_config

ROOT = Path(__file__).resolve().parents[2]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n", type=int, default=2000, help="measured cycles per case")
    p.add_argument("--warmup", type=int, default=200, help="cycles before measuring")
    p.add_argument("--period-s", type=float, default=0.001, help="command period (1 kHz)")
    p.add_argument("--sim-latency-s", type=float, default=0.0,
                   help="simulated drive's reply latency (can.sim.reply_latency_s)")
    p.add_argument("--interfaces", default="virtual,udp_multicast")
    p.add_argument("--protocols", default="mit,odrive",
                   help="mit (dm-j4310 request/response) and/or odrive (torque + RTR poll)")
    p.add_argument("--json", action="store_true")


def _pct(xs: list[float], q: float) -> float:
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def measure(motor, n: int, warmup: int, period_s: float) -> dict:
    motor.enable()
    lat: list[float] = []
    late = 0
    t0 = time.perf_counter()
    for i in range(n + warmup):
        motor.read()                                  # clear `fresh`
        t_cmd = time.perf_counter_ns()
        motor.command(0.0)
        deadline = t0 + (i + 1) * period_s
        while (d := deadline - time.perf_counter()) > 0:
            time.sleep(d)
        fb = motor.read()
        if i < warmup:
            continue
        if fb.fresh and fb.t_ns >= t_cmd:
            lat.append((fb.t_ns - t_cmd) / 1000.0)
        else:
            late += 1
    st = motor.status()
    lat.sort()
    if not lat:
        return {"n": 0, "late": late}
    return {"n": len(lat), "late": late, "p50_us": round(_pct(lat, .5), 1),
            "p90_us": round(_pct(lat, .9), 1), "p99_us": round(_pct(lat, .99), 1),
            "max_us": round(lat[-1], 1), "missed": st["missed"], "fault": st["fault"]}


def run_case(iface: str, proto: str, args: argparse.Namespace) -> dict:
    # ODrive: the encoder estimate polled after each command, so every protocol answers each
    # command with one reply (keys the others ignore)
    sets = [f"can.sim.reply_latency_s={args.sim_latency_s}", "can.watchdog_timeout_s=1.0",
            "can.reply_timeout_s=0.05", "can.sim.timeout_s=1.0", "can.max_missed_replies=1000",
            "can.odrive_poll_encoder=true", "can.sim.encoder_period_s=0"]
    sim_proc = None
    if iface == "virtual":
        sets.append(f'can.channel="bench-{os.getpid()}-{proto}"')
    else:
        grp = f"239.74.{random.randint(100, 250)}.{random.randint(1, 250)}"
        port = random.randint(40000, 59999)
        sets += ['can.interface="udp_multicast"', f'can.channel="{grp}"',
                 f'can.bus_options=["port={port}"]']
        dur = args.n * args.period_s * 3 + 30
        sim_proc = subprocess.Popen(
            ["timeout", "-s", "KILL", str(dur + 10), sys.executable, "-m", "common.cli.main",
             "can", "simulate", "--protocol", proto, "--duration-s", str(dur)] + sum((["--set", s] for s in sets), []),
            cwd=ROOT, stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
        if "ready" not in sim_proc.stdout.readline():
            raise RuntimeError("simulated drive process did not start")
    cfg = load_config(None, sets)
    try:
        if sim_proc is None:
            from sim.drives.host import make_sim_can_motor
            with make_sim_can_motor(proto, cfg), open_actuator(proto, cfg, "bench") as m:
                res = measure(m, args.n, args.warmup, args.period_s)
        else:
            with open_actuator(proto, cfg, "bench") as m:
                res = measure(m, args.n, args.warmup, args.period_s)
    finally:
        if sim_proc is not None:
            sim_proc.terminate()
            sim_proc.wait(timeout=10)
    return {"interface": iface, "protocol": proto, **res}


def run(args: argparse.Namespace) -> int:
    rows = [run_case(i, p, args) for i in args.interfaces.split(",") for p in args.protocols.split(",")]
    meta = {"period_s": args.period_s, "sim_latency_s": args.sim_latency_s, "n": args.n}
    if args.json:
        print(json.dumps({**meta, "cases": rows}))
        return 0
    print(f"CAN cycle time command → reply, driver + simulated drive, paced at "
          f"{1 / args.period_s:.0f} Hz, sim reply latency {args.sim_latency_s * 1e6:.0f} µs")
    print(f"{'interface':<14} {'protocol':<8} {'n':>5} {'late':>5} {'p50 µs':>8} {'p90 µs':>8} "
          f"{'p99 µs':>8} {'max µs':>8}")
    for r in rows:
        print(f"{r['interface']:<14} {r['protocol']:<8} {r['n']:>5} {r['late']:>5} "
              f"{r.get('p50_us', '-'):>8} {r.get('p90_us', '-'):>8} {r.get('p99_us', '-'):>8} "
              f"{r.get('max_us', '-'):>8}")
    return 0
