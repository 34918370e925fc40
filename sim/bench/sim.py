"""`teleop bench sim`: cost of one estimator step and the simulator's throughput.

An estimator step is output + update, as one side runs it every tick: on Python floats for one
joint (the real-time path) and on numpy arrays of 6 joints. Throughput is simulated seconds per
wall second: one run of the reference experiment, and a batch of 256 runs (counted as 256 × the
duration), which `sim.batch.experiment` runs in parts of the crate's batch loop, one a core, each
on its own thread without the GIL.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from common.cli.helpers import add_config_arguments, print_json, resolve_config, table
from common.config import ESTIMATOR_KINDS
from common.control.estimators import estimator_params, make_estimator


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--steps", type=int, default=20000, help="estimator steps timed per case")
    p.add_argument("--batch", type=int, default=256, help="runs in the batch throughput case")


def step_cost_us(kind: str, cfg, joints: int, steps: int) -> float:
    """Median over 5 repeats of the µs per output+update step."""
    spec = make_estimator(kind)
    p = estimator_params(cfg)
    dt = cfg.sim.dt_s
    if joints == 1:
        x1, x2, u = 0.1, 0.2, 0.05
    else:
        x1, x2, u = np.full(joints, 0.1), np.full(joints, 0.2), np.full(joints, 0.05)
    out_, upd = spec.output, spec.update
    best = []
    for _ in range(5):
        s = spec.init(p, x1, x2)
        t0 = time.perf_counter_ns()
        for _ in range(steps):
            o = out_(p, s, x1, x2)
            s = upd(p, s, o, x1, x2, u, dt)
        best.append((time.perf_counter_ns() - t0) / steps / 1e3)
    return float(np.median(best))


def side_step_us(cfg, mode: str, steps: int) -> float:
    """µs per whole side step (estimator, coupling in this delay mode, supervisor) on floats."""
    from common.packet import Packet
    from common.config import with_overrides
    from common.control.side import side_init, side_params, side_step
    from master_side.role import MASTER
    p = side_params(with_overrides(cfg, [f"bilateral.delay_mode={mode}"]), MASTER)
    remote = Packet(0.1, 0.2, 0.3, 5.0, 3.0, 0.0)
    best = []
    for _ in range(3):
        s = side_init(p, 0.0, 0.0)
        t0 = time.perf_counter_ns()
        for _ in range(steps):
            s, _o = side_step(p, s, 0.1, 0.2, remote, 0.001)
        best.append((time.perf_counter_ns() - t0) / steps / 1e3)
    return float(np.median(best))


def throughput(cfg, batch: int) -> float:
    from sim.batch.experiment import run_batch
    t0 = time.perf_counter()
    run_batch([cfg] * batch)
    return batch * cfg.sim.duration_s / (time.perf_counter() - t0)


def run(args: argparse.Namespace) -> int:
    cfg = resolve_config(args)
    steps = {k: {str(j): step_cost_us(k, cfg, j, args.steps) for j in (1, 6)} for k in ESTIMATOR_KINDS}
    from common.config import DELAY_MODES
    sides = {m: side_step_us(cfg, m, args.steps) for m in DELAY_MODES}
    single = throughput(cfg, 1)
    batch = throughput(cfg, args.batch)
    res = {"estimator_step_us": steps, "side_step_us": sides,
           "sim_seconds_per_second": {"single": single, f"batch_{args.batch}": batch},
           "duration_s": cfg.sim.duration_s}
    if args.json:
        print_json(res)
        return 0
    print(table([[k, v["1"], v["6"]] for k, v in steps.items()],
                ["estimator", "step µs, 1 joint (floats)", "step µs, 6 joints (numpy)"]))
    print("\nwhole side step (ASMADO, floats), µs: "
          + ", ".join(f"{m} {v:.1f}" for m, v in sides.items()))
    print(f"\nsimulator: {single:.1f} simulated s per wall s (one run), "
          f"{batch:.0f} (batch of {args.batch}), {cfg.sim.duration_s:g} s experiment")
    return 0
