"""`teleop sim`: one run of the reference experiment in the in-process simulator."""

from __future__ import annotations

import argparse

from common.cli.helpers import add_config_arguments, fmt, out_dir, print_json, resolve_config
from common.config import ESTIMATOR_KINDS
from sim.metrics import METRIC_NAMES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--estimator", choices=ESTIMATOR_KINDS, help="shorthand for --set estimator.kind=NAME")
    add_config_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object of the metrics")
    p.add_argument("--out", metavar="DIR", help="write an MCAP log of the run and PNG plots here")


def run(args: argparse.Namespace) -> int:
    from sim.experiment import run as run_sim
    extra = [f"estimator.kind={args.estimator}"] if args.estimator else []
    cfg = resolve_config(args, extra)
    out = out_dir(args.out)
    res = run_sim(cfg, record=out is not None)
    files = []
    if out is not None:
        from sim.plots import plot_run
        from sim.runlog import write_run_mcap
        name = f"sim-{cfg.estimator.kind}"
        files.append(write_run_mcap(res, out / f"{name}.mcap"))
        files.append(plot_run(res.traces, out / f"{name}.png",
                              f"{cfg.estimator.kind.upper()}, in-process simulator"))
    if args.json:
        print_json(res.metrics)
    else:
        print(f"estimator {cfg.estimator.kind}, wall stiffness {cfg.env.stiffness}, "
              f"one-way delay {cfg.link.m2s.delay_ms}/{cfg.link.s2m.delay_ms} ms (m→s/s→m)")
        for k in METRIC_NAMES:
            print(f"  {k:36s} {fmt(res.metrics[k])}")
        for f in files:
            print(f"wrote {f}")
    return 0
