"""`teleop sweep`: a grid over any config keys, run as one vectorised batch.

Example: ``teleop sweep --grid link.delay_ms=0,1,2,5 --grid env.stiffness=20,200,2000
--grid estimator.kind=dob,asmado --out out/sweep`` prints a table, writes ``sweep.csv`` and a
heat-map PNG (rows: the first grid key, columns: the second, one panel per value of the others).
"""

from __future__ import annotations

import argparse
import csv
import itertools

from common.cli.helpers import (Progress, add_config_arguments, out_dir, print_json,
                               resolve_config, table)
from common.config import all_keys, parse_value, with_overrides
from common.errors import ConfigError
from sim.batch.metrics import METRIC_NAMES

DEFAULT_HEATMAPS = ("stable", "max_sync_error_deg")
TABLE_METRICS = ("stable", "max_sync_error_deg", "max_sync_error_comp_deg", "chattering",
                 "force_estimation_error_rms")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--grid", metavar="KEY=V1,V2,...", action="append", default=[],
                   help="a config key and its values (repeatable; the product is run)")
    add_config_arguments(p)
    p.add_argument("--metrics", default=",".join(DEFAULT_HEATMAPS),
                   help=f"metrics drawn as heat maps (default {','.join(DEFAULT_HEATMAPS)})")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.add_argument("--out", metavar="DIR", default="out/sweep",
                   help="where sweep.csv and sweep.png go (default out/sweep)")


def parse_grid(items: list[str]) -> list[tuple[str, list]]:
    if not items:
        raise ConfigError("teleop sweep needs at least one --grid KEY=V1,V2,... "
                          "(e.g. --grid link.delay_ms=0,2,10)")
    known = set(all_keys()) | {f"link.{a}" for a in ("delay_ms", "jitter_ms", "loss",
                                                      "loss_model", "burst_length")}
    grid = []
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--grid {item!r}: expected KEY=V1,V2,...")
        key, vals = item.split("=", 1)
        key = key.strip()
        if key not in known:
            raise ConfigError(f"--grid {item!r}: unknown config key {key!r} "
                              f"(see `teleop config show`)")
        values = [parse_value(v.strip()) for v in vals.split(",") if v.strip()]
        if not values:
            raise ConfigError(f"--grid {item!r}: no values")
        grid.append((key, values))
    return grid


def sweep(base, grid: list[tuple[str, list]], progress=None) -> list[dict]:
    from sim.batch.experiment import run_batch
    keys = [k for k, _ in grid]
    combos = list(itertools.product(*(v for _, v in grid)))
    cfgs = [with_overrides(base, [f"{k}={_lit(v)}" for k, v in zip(keys, combo)]) for combo in combos]
    results = run_batch(cfgs, progress=progress)
    return [{**dict(zip(keys, combo)), **r.metrics} for combo, r in zip(combos, results)]


def _lit(v) -> str:
    return f'"{v}"' if isinstance(v, str) else str(v).lower() if isinstance(v, bool) else str(v)


def run(args: argparse.Namespace) -> int:
    grid = parse_grid(args.grid)
    base = resolve_config(args)
    metrics = [m.strip() for m in args.metrics.split(",") if m.strip()]
    for m in metrics:
        if m not in METRIC_NAMES:
            raise ConfigError(f"--metrics: {m!r} is not one of {', '.join(METRIC_NAMES)}")
    n = 1
    for _, v in grid:
        n *= len(v)
    prog = Progress(f"sweep of {n} runs")
    rows = sweep(base, grid, progress=prog)
    prog.done()
    out = out_dir(args.out)
    keys = [k for k, _ in grid]
    csv_path = out / "sweep.csv"
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=[*keys, *METRIC_NAMES])
        w.writeheader()
        w.writerows(rows)
    from sim.logs.plots import plot_heatmaps
    png = plot_heatmaps(rows, keys, metrics, out / "sweep.png",
                        log_metrics=("max_sync_error_deg", "max_sync_error_comp_deg", "chattering",
                                     "force_estimation_error_rms", "chattering_hf_rms"))
    if args.json:
        print_json(rows)
        return 0
    cols = [*keys, *[m for m in TABLE_METRICS]]
    print(table([[r[c] for c in cols] for r in rows], cols))
    print(f"wrote {csv_path}\nwrote {png}")
    return 0
