"""`teleop plot FILE...`: the paper's panels from one or both MCAP logs."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from common.errors import LogError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="a master log, a slave log, or both")
    p.add_argument("--out", metavar="FILE.png", help="where the PNG goes (default: beside the first log)")
    p.add_argument("--duration", type=float, help="experiment seconds to draw (default: all)")


def run(args: argparse.Namespace) -> int:
    from sim.logs.metrics import load_pair, measured_if_no_truth, pair_traces
    from sim.logs.plots import plot_run
    logs = load_pair(args.files)
    if not logs:
        raise LogError(f"no /master/tick or /slave/tick in {', '.join(args.files)}")
    out = Path(args.out) if args.out else Path(args.files[0]).with_suffix(".png")
    from sim.logs.metrics import log_joints
    n = max(log_joints(d) for d in logs.values())
    if n > 1 and set(logs) == {"master", "slave"}:      # an arm: a panel row per joint
        from sim.logs.plots import plot_joints
        per = [pair_traces(logs["master"], logs["slave"], args.duration, joint=k) for k in range(n)]
        print(f"wrote {plot_joints(per, out, f'master and slave, an arm of {n} joints')}")
        return 0
    if n > 1:
        raise LogError(f"an arm's log ({n} joints): plot it with both the master's and the "
                       f"slave's log")
    if set(logs) == {"master", "slave"}:
        measured: list[str] = []
        tr = pair_traces(logs["master"], logs["slave"], args.duration, measured=measured)
        title = "master and slave"
    else:
        role = next(iter(logs))
        a, used = measured_if_no_truth(logs[role].arrays(f"/{role}/tick"))
        measured = [role] if used else []
        w = a["t_s"] >= 0
        s, o = ("m", "s") if role == "master" else ("s", "m")
        tr = {"t": a["t_s"][w], f"x_{s}": a["x_true"][w], f"x_{o}": a["remote_x1"][w],
              f"f_{s}": a["f_ext_true"][w], f"uf_{s}": a["u_f"][w], f"f_{o}": np.full(w.sum(), np.nan),
              f"uf_{o}": a["remote_uf"][w], f"sigma_{s}": a["sigma"][w], f"sigma_{o}": np.full(w.sum(), np.nan),
              f"phihat_{s}": a["phi_hat"][w], f"phihat_{o}": np.full(w.sum(), np.nan), "x_h": a["x_h"][w]}
        title = f"{role} log only (the other side as received)"
    if measured:
        # a motor log: the drive reports no true state, so the measured one is drawn
        title += f" (measured positions: {', '.join(measured)})"
    print(f"wrote {plot_run(tr, out, title)}")
    return 0
