"""What one side step costs for an arm of N joints: the step over numpy arrays of the N joints,
beside N single-joint steps on floats (`teleop bench joint`; docs/arm.md has figures).

CPU time of the calling thread (`time.thread_time_ns`), the best of several batches, so other
load on a shared machine inflates the figures little.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from common.config import joint_configs, load_config
from common.control import side as sd
from common.control.arm import arm_init, arm_params, arm_step
from common.packet import Packet
from master_side.role import MASTER
from sim.batch.arm import arm_overrides


def _steps(p: sd.SideParams, x: Any, rp: Packet, k: int) -> float:
    s = sd.side_init(p, x, x)
    t0 = time.thread_time_ns()
    for i in range(k):
        s, _ = sd.side_step(p, s, x + 1e-3 * i, x, rp, 1e-3)
    return (time.thread_time_ns() - t0) / k / 1e3


def _arm_steps(ps: tuple, x: Any, rp: Packet, k: int) -> float:
    s = arm_init(ps, x, x)
    t0 = time.thread_time_ns()
    for i in range(k):
        s, _ = arm_step(ps, s, x + 1e-3 * i, x, rp, 1e-3)
    return (time.thread_time_ns() - t0) / k / 1e3


def bench(n: int, steps: int = 500, batches: int = 5) -> dict[str, float]:
    """µs per tick of an arm of `n` joints: numpy over the joints, per-joint floats alone, and
    per-joint floats gathered into the arm's arrays (`common.control.arm.arm_step`)."""
    cfg = load_config(None, arm_overrides(n))
    arm = sd.side_params(cfg, MASTER)
    xa = np.zeros(n)
    rpa = Packet(*(np.zeros(n) for _ in range(6)))
    singles = [sd.side_params(j, MASTER) for j in joint_configs(cfg)]
    rpf = Packet(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    numpy_us = min(_steps(arm, xa, rpa, steps) for _ in range(batches))
    float_us = min(sum(_steps(p, 0.0, rpf, steps) for p in singles) for _ in range(batches))
    ps = arm_params(cfg, MASTER)
    arm_us = min(_arm_steps(ps, xa, rpa, steps) for _ in range(batches))
    return {"joints": n, "numpy_us": numpy_us, "floats_us": float_us, "arm_floats_us": arm_us}


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--joints", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--steps", type=int, default=500)


def run(a: argparse.Namespace) -> int:
    print(json.dumps([bench(n, a.steps) for n in a.joints], indent=1))
    return 0
