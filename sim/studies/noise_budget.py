"""Where a sliding-mode estimator's force value gets its noise: one run, term by term.

``teleop study noise --set measurement.preset=encoder14`` runs the in-process simulator
once (SMADO or ASMADO: ``--set estimator.kind=...``) and prints, per side, the RMS and the total
variation per second (the chattering metric's formula) of each term of the force value
u_f = T̂ + φ̂ sign(σ) + κ σ + (M_n λ − B_n) ė, and the RMS error of the velocity the estimator
lives on. docs/real-sensors.md quotes its output.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from common.config import load_config
from common.control.estimators import estimator_params


def budget(cfg) -> dict:
    from sim.batch.experiment import run
    r = run(cfg, record=True)
    t, dt = r.traces, cfg.sim.dt_s
    ep = estimator_params(cfg)
    out: dict = {"metrics": {k: r.metrics[k] for k in ("max_sync_error_deg",
                                                       "force_estimation_error_rms",
                                                       "chattering")}}
    for side in "ms":
        sigma, phi = t[f"sigma_{side}"], t[f"phihat_{side}"]
        sw = phi * np.sign(sigma) if cfg.estimator.boundary_layer == 0 else phi * np.clip(
            sigma / cfg.estimator.boundary_layer, -1.0, 1.0)
        ks = ep.reach_gain * sigma
        terms = {"u_f - T_f": t[f"uf_{side}"] - t[f"f_{side}"],
                 "T_hat - T_f": t[f"that_{side}"] - t[f"f_{side}"],
                 "phi_hat sw(sigma)": sw, "kappa sigma": ks,
                 "(M_n lambda - B_n) e_dot": t[f"uc_{side}"] - sw - ks,
                 "velocity error": t[f"x2_{side}"] - t[f"v_{side}"]}
        out[side] = {name: {"rms": float(np.sqrt(np.mean(a ** 2))),
                            "tv_per_s": float(np.abs(np.diff(a)).sum() / (len(a) * dt))}
                     for name, a in terms.items()}
        out[side]["phi_hat mean"] = float(phi.mean())
    return out


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--config", help="TOML file")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, ["estimator.kind=asmado", *args.overrides])
    print(json.dumps(budget(cfg), indent=2))
    return 0
