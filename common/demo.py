"""`teleop demo`: master and slave as two OS processes over Zenoh on loopback, then a summary.

The master listens on a free loopback port and the slave connects (either may start first). Both run the paper's experiment in real time on simulated
plants and log to MCAP. Afterwards the spec's metrics are computed from the two logs and printed
beside those of the in-process simulator with the same settings and the one-way delay the link
actually measured, rounded to whole samples.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from .cli_common import Progress, add_config_arguments, print_json, resolve_config, table
from .config import with_overrides
from .errors import TeleopError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, metavar="S", help="experiment time (default "
                   "runtime.duration_s, 20 s: the paper's experiment)")
    add_config_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", metavar="DIR", default="out/demo", help="logs and plots (default out/demo)")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def teleop_argv() -> list[str]:
    exe = Path(sys.executable).with_name("teleop")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "common.cli"]


def _stop(proc: subprocess.Popen, grace_s: float = 3.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def run_pair(cfg, overrides: list[str], config_file: str | None, out: Path, progress: Progress | None
             ) -> dict:
    """Start slave and master, wait for both, return their summaries and log paths."""
    port = free_port()
    common = [*( ["--config", config_file] if config_file else []), *sum((["--set", o] for o in overrides), [])]
    logs = {r: out / f"{r}.mcap" for r in ("master", "slave")}
    sums = {r: out / f"{r}-summary.json" for r in ("master", "slave")}
    errs = {r: out / f"{r}.stderr.txt" for r in ("master", "slave")}
    endpoint = f'"tcp/127.0.0.1:{port}"'
    role_sets = {"master": ["--set", f"zenoh.listen=[{endpoint}]"],
                 "slave": ["--set", f"zenoh.connect=[{endpoint}]"]}
    procs: dict[str, subprocess.Popen] = {}
    files = {}
    budget = cfg.runtime.duration_s + cfg.runtime.linger_s + 15.0
    t0 = time.monotonic()
    try:
        for role in ("master", "slave"):
            files[role] = open(errs[role], "w")
            procs[role] = subprocess.Popen(
                [*teleop_argv(), role, *common, *role_sets[role], "--log", str(logs[role]),
                 "--summary", str(sums[role])],
                stdout=files[role], stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        while any(p.poll() is None for p in procs.values()):
            el = time.monotonic() - t0
            if progress:
                progress(min(el, cfg.runtime.duration_s), cfg.runtime.duration_s)
            if el > budget:
                raise TeleopError(f"demo: the processes did not finish within {budget:.0f} s; "
                                  f"see {errs['master']} and {errs['slave']}")
            time.sleep(0.2)
    finally:
        for p in procs.values():
            _stop(p)
        for f in files.values():
            f.close()
    for role, p in procs.items():
        if p.returncode != 0:
            tail = errs[role].read_text().strip().splitlines()[-3:]
            raise TeleopError(f"demo: the {role} process failed (exit {p.returncode}): "
                              + " | ".join(tail))
    return {"logs": logs, "summaries": {r: json.loads(sums[r].read_text()) for r in sums},
            "stderr": errs}


def run(args: argparse.Namespace) -> int:
    from sim.experiment import run as run_sim
    from sim.logmetrics import pair_metrics
    from sim.metrics import METRIC_NAMES
    from sim.plots import plot_run

    overrides = list(args.overrides)
    if args.duration is not None:
        overrides.append(f"runtime.duration_s={args.duration}")
    cfg = resolve_config(argparse.Namespace(config=args.config, overrides=overrides))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    prog = Progress("demo: master and slave over Zenoh, real time", enabled=not args.json)
    pair = run_pair(cfg, overrides, args.config, out, prog)
    prog.done()
    dt = cfg.runtime.period_s
    pm = pair_metrics([str(p) for p in pair["logs"].values()], dt, cfg.runtime.duration_s)
    two = pm["metrics"]
    delays = two.pop("one_way_delay_ms")
    samples = {d: max(0, int(round(delays[d]["p50_ms"] * 1e-3 / dt))) for d in ("m2s", "s2m")}
    sim_cfg = with_overrides(cfg, [f"sim.duration_s={cfg.runtime.duration_s}", f"sim.dt_s={dt}",
                                   f"link.m2s.delay_ms={samples['m2s'] * dt * 1e3}",
                                   f"link.s2m.delay_ms={samples['s2m'] * dt * 1e3}"])
    inproc = run_sim(sim_cfg).metrics
    plot = plot_run(pm["traces"], out / "demo.png",
                    f"two processes over Zenoh: {cfg.estimator.kind.upper()}, "
                    f"delay mode {cfg.bilateral.delay_mode}")
    loops = {}
    for role, s in pair["summaries"].items():
        lp = s["loop"]
        loops[role] = {"period_jitter_us": lp["period_jitter_us"], "lateness_us": lp["lateness_us"],
                       "compute_us": lp["compute_us"], "overruns": lp["overruns"], "ticks": lp["ticks"]}
    result = {
        "two_process": two, "in_process": inproc, "loop": loops,
        "link": {"one_way_delay_ms": delays, "delay_samples_used_in_process": samples,
                 "loss": {r: s.get("link", {}).get("loss") for r, s in pair["summaries"].items()}},
        "files": {"master_log": str(pair["logs"]["master"]), "slave_log": str(pair["logs"]["slave"]),
                  "plot": str(plot)},
    }
    if args.json:
        print_json(result)
        return 0
    print(f"Paper's experiment, {cfg.estimator.kind.upper()}, wall K_e={cfg.env.stiffness}, "
          f"delay mode {cfg.bilateral.delay_mode}, {cfg.runtime.duration_s:g} s in real time")
    print(f"measured one-way delay (age of the remote values used), p50/p99: "
          f"m→s {delays['m2s']['p50_ms']:.2f}/{delays['m2s']['p99_ms']:.2f} ms, "
          f"s→m {delays['s2m']['p50_ms']:.2f}/{delays['s2m']['p99_ms']:.2f} ms; "
          f"in-process run uses {samples['m2s']}/{samples['s2m']} samples")
    rows = [[k, two[k], inproc[k]] for k in METRIC_NAMES]
    print(table(rows, ["metric", "two processes (Zenoh)", "in-process sim"]))
    for role, lp in loops.items():
        j = lp["period_jitter_us"]
        print(f"{role} loop at {1 / dt:.0f} Hz: period jitter p50/p99/max {j['p50']:.0f}/"
              f"{j['p99']:.0f}/{j['max']:.0f} µs, {lp['overruns']} overruns in {lp['ticks']} ticks")
    print(f"logs: {pair['logs']['master']} {pair['logs']['slave']}\nplot: {plot}")
    return 0
