"""The 7-DOF arm beside independent joints: every case of `sim.batch.arm_experiment.CASES`
(where the modelled load leaves the force estimate, gravity, feed-forward, inertial terms) with
the same settings, their force-estimation RMS and its ratio to the independent joints
(docs/coupled-arm.md).

    teleop study arm --json
"""

from __future__ import annotations

import argparse
import json

from common.arm_model import ARM7_HOME_DEG
from common.errors import ConfigError


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    ap.add_argument("--table-start", type=float, default=0.0, help="Table I time at the start (s)")
    ap.add_argument("--home", type=str, default=",".join(f"{a:g}" for a in ARM7_HOME_DEG),
                    help="home pose, deg per joint, comma-separated")
    ap.add_argument("--settle", type=float, default=0.5, help="metrics from this time on (s)")
    ap.add_argument("--estimator", default="asmado")
    ap.add_argument("--json", action="store_true", help="everything as JSON")


def run(a: argparse.Namespace) -> int:
    from sim.batch.arm_experiment import compare
    try:
        home = tuple(float(v) for v in a.home.split(","))
    except ValueError:
        raise ConfigError(f"--home {a.home!r} is not a comma-separated list of numbers") from None
    if not a.settle < a.duration:
        raise ConfigError(f"--duration {a.duration:g} must exceed --settle {a.settle:g}: the "
                          "metrics start at --settle")
    res = compare(duration_s=a.duration, table_start_s=a.table_start, home_deg=home,
                  estimator=a.estimator, settle_s=a.settle)
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"{'case':30s} {'force est. RMS':>14s} {'× indep.':>9s} {'sync RMS deg':>12s} stable")
    for name, c in res["cases"].items():
        p = c["pooled"]
        left = p["left_1rad_at_s"]
        print(f"{name:30s} {p['force_estimation_error_rms']:14.4f} "
              f"{res['force_estimation_rms_ratio'][name]:9.2f} {p['rms_sync_error_deg']:12.4f} "
              f"{p['stable']}"
              + ("" if left is None else f" (a joint left ±1 rad at {left:.3f} s)"))
    return 0
