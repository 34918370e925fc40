"""The delay-robustness study: every delay mode over a delay × wall-stiffness grid.

    teleop study delay [--modes plain,tdpa,wave,predict] [--estimators asmado,dob]
                       [--delays-ms 0,1,2,5,10,20,50,100] [--stiffness 20,200,2000]
                       [--set KEY=VALUE ...]

prints one markdown row per run (the tables of `docs/delay-modes.md`). All runs go through one
`run_batch` call, so runs that share a mode and an estimator advance together.
"""

from __future__ import annotations

import argparse
import sys
import time

from common.config import load_config
from sim.batch.experiment import run_batch

COLUMNS = ("stable", "max_sync_error_deg", "max_sync_error_comp_deg", "chattering",
           "force_estimation_error_rms", "max_resultant_force")


def grid(modes, estimators, delays_ms, stiffness, extra=()):
    """(label, config) for every cell of the grid."""
    out = []
    for mode in modes:
        for est in estimators:
            for d in delays_ms:
                for k in stiffness:
                    over = [f'bilateral.delay_mode="{mode}"', f'estimator.kind="{est}"',
                            f"link.delay_ms={d}", f"env.stiffness={k}", *extra]
                    out.append(((mode, est, d, k), load_config(None, over)))
    return out


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--modes", default="plain,tdpa,wave,predict,filtered_tdpa,matched")
    ap.add_argument("--estimators", default="asmado,dob")
    ap.add_argument("--delays-ms", default="0,1,2,5,10,20,50,100")
    ap.add_argument("--stiffness", default="20,200,2000")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--two-process", action="store_true",
                    help="run each cell as `teleop demo` (two real processes over Zenoh, real "
                         "time, injected delay) instead of the in-process simulator")
    ap.add_argument("--duration", type=float, default=20.0, help="--two-process: seconds per run")
    ap.add_argument("--out", default="out/delay-study", help="--two-process: where the logs go")


def run(a: argparse.Namespace) -> int:
    if a.two_process:
        return two_process(a)
    cells = grid(a.modes.split(","), a.estimators.split(","),
                 [float(x) for x in a.delays_ms.split(",")],
                 [float(x) for x in a.stiffness.split(",")], a.set)
    t0 = time.perf_counter()
    res = run_batch([c for _, c in cells])
    print("| mode | estimator | delay ms | stiffness | " + " | ".join(COLUMNS) + " |")
    print("|" + "---|" * (4 + len(COLUMNS)))
    for (label, _), r in zip(cells, res):
        vals = [_fmt(r.metrics.get(c)) for c in COLUMNS]
        print("| " + " | ".join(_fmt(x) for x in label) + " | " + " | ".join(vals) + " |")
    print(f"\n{len(cells)} runs in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


def two_process(a: argparse.Namespace) -> int:
    """The same table from real two-process runs (each cell a `teleop demo --json`)."""
    import json
    import subprocess
    from pathlib import Path
    from sim.commands.demo import teleop_argv
    print("| mode | estimator | delay ms | stiffness | " + " | ".join(COLUMNS)
          + " | in-process max_sync_error_comp_deg | in-process chattering |")
    print("|" + "---|" * (6 + len(COLUMNS)))
    for mode in a.modes.split(","):
        for est in a.estimators.split(","):
            for d in a.delays_ms.split(","):
                for k in a.stiffness.split(","):
                    out = Path(a.out) / f"{mode}-{est}-{d}ms-K{k}"
                    sets = [f"bilateral.delay_mode={mode}", f"estimator.kind={est}",
                            f"link.delay_ms={d}", f"env.stiffness={k}", *a.set]
                    r = subprocess.run([*teleop_argv(), "demo", "--json", "--duration", str(a.duration),
                                        "--out", str(out), *sum((["--set", x] for x in sets), [])],
                                       capture_output=True, text=True, timeout=a.duration + 120)
                    if r.returncode != 0:
                        print(f"| {mode} | {est} | {d} | {k} | failed: {r.stderr.strip()[-200:]} |")
                        continue
                    j = json.loads(r.stdout)
                    two, inp = j["two_process"], j["in_process"]
                    vals = [_fmt(two.get(c)) for c in COLUMNS]
                    print(f"| {mode} | {est} | {d} | {k} | " + " | ".join(vals) + " | "
                          + f"{_fmt(inp['max_sync_error_comp_deg'])} | {_fmt(inp['chattering'])} |",
                          flush=True)
    return 0
