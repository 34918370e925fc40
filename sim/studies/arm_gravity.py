"""The reference arm from the config on independent joints and on the coupled URDF arm with
gravity, through the batch simulator: force-estimation RMS per side and its ratio
(docs/coupled-arm.md, "From the config").

    teleop study arm-gravity --duration 20 --estimator asmado
"""

from __future__ import annotations

import argparse
import json
import math

LOAD_MODELS = ("dynamics",)
SIDES = ("", "_master", "_slave")


def check(duration_s: float, estimator: str, load_models: tuple[str, ...] = LOAD_MODELS,
          overrides: tuple[str, ...] = ()) -> dict:
    from common.config import load_config
    from sim.batch.arm import arm_overrides
    from sim.batch.coupled_arm import ARM7_URDF
    from sim.batch.experiment import run_batch

    ov = [*arm_overrides(7), f"sim.duration_s={duration_s}", f"estimator.kind={estimator}",
          *overrides]
    names = ("independent", *load_models)
    cfgs = [load_config(None, ov)] + [
        load_config(None, ov + [f"arm.urdf={ARM7_URDF}", f"arm.load_model={m}"])
        for m in load_models]
    out: dict = {}
    for name, r in zip(names, run_batch(cfgs)):
        row = {f"force_estimation_error_rms{s}": math.sqrt(
            sum(m[f"force_estimation_error_rms{s}"] ** 2 for m in r.joints) / len(r.joints))
            for s in SIDES}
        row["stable"] = all(m["stable"] for m in r.joints)
        out[name] = row
    for name in load_models:
        for s in SIDES:
            k = f"force_estimation_error_rms{s}"
            base = out["independent"][k]
            out[name][f"ratio{s}"] = out[name][k] / base if base > 0 else float("nan")
    return out


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    ap.add_argument("--estimator", default="asmado")
    ap.add_argument("--load-model", action="append", choices=("none", "gravity", "dynamics"),
                    help="arm.load_model to run (repeat; default dynamics)")
    ap.add_argument("--json", action="store_true")


def run(a: argparse.Namespace) -> int:
    res = check(a.duration, a.estimator, tuple(a.load_model or LOAD_MODELS))
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    for name, r in res.items():
        ratios = "" if name == "independent" else "  ×indep. " + " / ".join(
            f"{r['ratio' + s]:.2f}" for s in SIDES)
        print(f"{name:12s} both {r['force_estimation_error_rms']:.4f}  master "
              f"{r['force_estimation_error_rms_master']:.4f}  slave "
              f"{r['force_estimation_error_rms_slave']:.4f}  stable {r['stable']}{ratios}")
    return 0
