"""An arm's CAN cycle: `CanArm` against N simulated drives on one bus (`SimBus`, a thread of
this process, python-can `virtual`), paced at --period-s on absolute deadlines. Per tick: read()
(collect, waiting up to --collect-s for the previous batch), then command() of all joints.
Reports the batch cycle (all commands sent → last reply in), the share of ticks whose read saw
every joint's reply to the previous batch, and the ticks whose deadline had passed already.

    teleop bench can-arm --joints 8 --fd --ticks 3000 --json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
import uuid

import numpy as np

from common.actuator import open_actuator
from common.config import joint_configs, load_config
from common.motors import protocols
from sim.drives.host import SimBus


def bench(joints: int, fd: bool, ticks: int, period_s: float, collect_s: float,
          sim_latency_s: float, io_mode: str, protocol: str = protocols.DEFAULT) -> dict:
    ch = "arm-bench-" + uuid.uuid4().hex[:8]
    spec = protocols.get(protocol)
    cfg = load_config(None, [f'actuator.kind="{protocol}"', f"joints={joints}",
                             f"runtime.period_s={period_s}",
                             f'can.channel="{ch}"', f"can.fd={str(fd).lower()}",
                             f'can.io_mode="{io_mode}"', f"can.collect_timeout_s={collect_s}",
                             f"can.sim.reply_latency_s={sim_latency_s}",
                             "can.watchdog_timeout_s=0.5", "can.sim.timeout_s=0.5",
                             "can.reply_timeout_s=0.05", "can.max_bus_load=1.0"])
    # joint i is drive id i + 1 (joint_configs checks each)
    cfg = dataclasses.replace(cfg, joint=[{"can": {spec.id_key: i + 1}} for i in range(joints)])
    with SimBus(protocol, joint_configs(cfg)).start():
        with open_actuator(protocol, cfg, "bench") as arm:
            arm.enable()
            u = np.zeros(joints)
            complete = late = 0
            period_ns = int(period_s * 1e9)
            deadline = time.perf_counter_ns()
            for _ in range(ticks):
                fb = arm.read()
                complete += bool(fb.fresh.all())
                arm.command(u)
                deadline += period_ns
                now = time.perf_counter_ns()
                if now >= deadline:
                    late += 1
                    deadline = now
                else:
                    time.sleep((deadline - now) / 1e9)
            st = arm.status()
    bus = next(iter(st["buses"].values()))
    return dict(joints=joints, fd=fd, io_mode=io_mode, ticks=ticks, period_s=period_s,
                collect_s=collect_s, sim_latency_s=sim_latency_s,
                bus_load=next(iter(st["bus_load"].values())),
                complete_share=complete / ticks, late_ticks=late, cycle_us=bus["cycle_us"],
                missed=sum(j["missed"] for j in st["joints"]), fault=st["fault"])


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--joints", type=int, default=8)
    p.add_argument("--fd", action="store_true")
    p.add_argument("--ticks", type=int, default=3000)
    p.add_argument("--period-s", type=float, default=0.001)
    p.add_argument("--collect-s", type=float, default=0.0005,
                   help="can.collect_timeout_s: read() waits this long at most for all replies")
    p.add_argument("--sim-latency-s", type=float, default=0.0002)
    p.add_argument("--io-mode", choices=("thread", "poll"), default="poll")
    p.add_argument("--json", action="store_true")


def run(a: argparse.Namespace) -> int:
    r = bench(a.joints, a.fd, a.ticks, a.period_s, a.collect_s, a.sim_latency_s, a.io_mode)
    if a.json:
        print(json.dumps(r))
    else:
        c = r["cycle_us"]
        print(f"{r['joints']} joints ({'FD' if r['fd'] else 'classic'}, {r['io_mode']}): cycle "
              f"p50 {c.get('p50_us', float('nan')):.0f} us p99 {c.get('p99_us', float('nan')):.0f}"
              f" us; all replies in {r['complete_share']:.1%} of ticks; late ticks "
              f"{r['late_ticks']}; missed {r['missed']}; fault {r['fault'] or 'none'}")
    return 0
