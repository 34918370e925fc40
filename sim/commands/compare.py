"""`teleop compare`: DOB, ASMO, SMADO and ASMADO on the same experiment, beside the paper."""

from __future__ import annotations

import argparse

from common.cli.helpers import (Progress, add_config_arguments, out_dir, print_json,
                               resolve_config, table)
from common.config import ESTIMATOR_KINDS, with_overrides

# The paper's hardware results on this experiment (Fig. 9): maximum synchronisation error, deg.
PAPER_MAX_SYNC_DEG = {"dob": 0.0515, "asmo": 0.0506, "smado": 0.0235, "asmado": 0.0274}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("--json", action="store_true", help="one JSON object keyed by estimator name")
    p.add_argument("--out", metavar="DIR", help="write the Fig. 8 and Fig. 9 PNGs here")


def compare(cfg, record: bool, progress=None) -> dict:
    from sim.batch.experiment import run_batch
    cfgs = [with_overrides(cfg, [f"estimator.kind={k}"]) for k in ESTIMATOR_KINDS]
    return dict(zip(ESTIMATOR_KINDS, run_batch(cfgs, record=record, progress=progress)))


def run(args: argparse.Namespace) -> int:
    cfg = resolve_config(args)
    out = out_dir(args.out)
    prog = Progress("compare", enabled=not args.json)
    results = compare(cfg, record=out is not None, progress=prog)
    prog.done()
    files = []
    if out is not None:
        from sim.logs.plots import plot_compare, plot_run
        files.append(plot_compare({k: r.traces for k, r in results.items()}, out / "fig9-compare.png"))
        files.append(plot_run(results["asmado"].traces, out / "fig8-asmado.png",
                              "ASMADO: positions, forces, σ, φ̂ (in-process simulator)"))
    if args.json:
        print_json({k: r.metrics for k, r in results.items()})
        return 0
    rows = []
    for k, r in results.items():
        m = r.metrics
        rows.append([k.upper(), m["max_sync_error_deg"], PAPER_MAX_SYNC_DEG[k], m["rms_sync_error_deg"],
                     m["max_resultant_force"], m["force_estimation_error_rms"], m["chattering"],
                     m["stable"]])
    print(f"Reference experiment: wall K_e={cfg.env.stiffness} at {cfg.env.wall_position} deg, "
          f"measurement {cfg.measurement.mode}, one-way delay {cfg.link.m2s.delay_ms} ms")
    print(table(rows, ["estimator", "max sync (deg)", "paper (deg)", "rms sync (deg)",
                       "max |Tm+Ts|", "force est rms", "chattering", "stable"]))
    for f in files:
        print(f"wrote {f}")
    return 0
