"""`teleop sim`: one run of the reference experiment in the in-process simulator."""

from __future__ import annotations

import argparse

from common.cli.helpers import add_config_arguments, fmt, out_dir, print_json, resolve_config
from common.config import ESTIMATOR_KINDS
from sim.batch.metrics import METRIC_NAMES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--estimator", choices=ESTIMATOR_KINDS, help="shorthand for --set estimator.kind=NAME")
    add_config_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object of the metrics")
    p.add_argument("--out", metavar="DIR", help="write an MCAP log of the run and PNG plots here")


def run(args: argparse.Namespace) -> int:
    from sim.batch.experiment import run as run_sim
    extra = [f"estimator.kind={args.estimator}"] if args.estimator else []
    cfg = resolve_config(args, extra)
    out = out_dir(args.out)
    res = run_sim(cfg, record=out is not None)
    if res.joints:
        return _print_arm(cfg, res, out, args.json)
    files = []
    if out is not None:
        from sim.logs.plots import plot_run
        from sim.logs.runlog import write_run_mcap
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


def _print_arm(cfg, res, out, as_json: bool) -> int:
    """An arm's run: the metrics of each joint, and with `out` a plot with a row per joint."""
    files = []
    if out is not None:
        from sim.logs.plots import plot_joints
        per = [{k: v[:, j] for k, v in res.traces.items()} for j in range(cfg.joints)]
        files.append(plot_joints(per, out / f"sim-{cfg.estimator.kind}-joints.png",
                                 f"{cfg.estimator.kind.upper()}, in-process simulator, "
                                 f"{cfg.joints} joints"))
    if as_json:
        print_json({"joints": res.joints, "files": [str(f) for f in files]})
        return 0
    print(f"estimator {cfg.estimator.kind}, an arm of {cfg.joints} joints, one-way delay "
          f"{cfg.link.m2s.delay_ms}/{cfg.link.s2m.delay_ms} ms (m→s/s→m)")
    print(f"  {'metric':36s} " + " ".join(f"{'joint ' + str(j):>10s}" for j in range(cfg.joints)))
    for k in METRIC_NAMES:
        print(f"  {k:36s} " + " ".join(f"{fmt(m[k]):>10s}" for m in res.joints))
    for f in files:
        print(f"wrote {f} (the first joints; MCAP logs of simulated arms are not written)")
    return 0
