"""Where ASMADO's lead over DOB goes on a quantised sensor: oracle runs that bound it.

``teleop study floor STUDY [--set KEY=VALUE ...]`` runs DOB and ASMADO in the
in-process simulator over one study's grid and prints a markdown table (DOB and ASMADO max sync
error / force-estimation RMS / chattering, and the issue's three ratios). docs/real-sensors.md
quotes the output of each.

- ``lag``: the luenberger observer on a position with no quantisation to speak of (2^30 counts),
  over its bandwidth: the observer's lag alone, without the sensor's noise.
- ``delay``: exact states, `measurement.delay_samples` old: the estimators told the truth late.
- ``resolution``: the `encoder17` preset's sensor over `counts_per_rev`, with the sensor's own
  filtered difference (`measured`) and the paper's sign terms.
- ``fed``: the luenberger observer of the `encoder17` preset given the estimator's own force
  (its output at the previous measurement, from its state after the last update) as a known
  input beside the command, so that its disturbance state carries only the residual, over its
  bandwidth.
- ``kalman``: the luenberger slot with the steady-state Kalman gains of the same (x, v, d) model,
  R = q²/12 for the position resolution q the side sees and a random walk of d of variance Q per
  sample, over Q: the best linear estimate for that noise model, however fast the force moves.

The Kalman gains are a study, not a state estimate of the project: they do not beat the
triple-pole observer (docs/real-sensors.md), so the study puts them in the observer's place for
its runs only.
"""

from __future__ import annotations

import argparse
import contextlib
from typing import Iterator

import numpy as np

from common.config import Config, load_config

KINDS = ("dob", "asmado")

STUDIES = {
    "lag": ("measurement.observer_bandwidth_hz", (5, 10, 20, 40, 80, 160),
            ["measurement.mode=quantized", "measurement.counts_per_rev=1073741824",
             "measurement.state_estimate=luenberger"]),
    "delay": ("measurement.delay_samples", (0, 1, 2, 3, 5, 10), []),
    "resolution": ("measurement.counts_per_rev",
                   (131072, 1048576, 2097152, 4194304, 8388608, 16777216),
                   ["measurement.preset=encoder17", "measurement.state_estimate=measured",
                    "measurement.sigma_dead_zone_dps=0", "measurement.chi_boundary_layer_dps=0"]),
    "fed": ("measurement.observer_bandwidth_hz", (5, 10, 20, 40, 80),
            ["measurement.preset=encoder17"]),
    "kalman": ("Q", (1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1.0, 100.0),
               ["measurement.preset=encoder14", "measurement.state_estimate=luenberger"]),
}


def position_resolution_deg(cfg: Config) -> float:
    """One step of the position the side receives: the joint's count, or the MIT reply's
    16-bit position field if that is coarser."""
    from sim.batch.models import P_FIELD_BITS, measure_params
    mp = measure_params(cfg)
    q = mp.resolution_deg if mp.quantized else 0.0
    if mp.fields:
        q = max(q, 2.0 * mp.p_max_deg / ((1 << P_FIELD_BITS) - 1))
    return q


def kalman_gains(a22: float, a23: float, dt: float, r: float, q_d: float
                 ) -> tuple[float, float, float]:
    """Steady-state gains of the current-form Kalman filter on x⁺ = x + dt v,
    v⁺ = a22 v + a23 d (+ input), d⁺ = d + w (var w = q_d), y = x + n (var n = r)."""
    A = np.array([[1.0, dt, 0.0], [0.0, a22, a23], [0.0, 0.0, 1.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    Q = np.diag([0.0, 0.0, q_d])
    P = np.eye(3) * r
    K = np.zeros((3, 1))
    for _ in range(100_000):
        Pm = A @ P @ A.T + Q
        K_new = Pm @ C.T / ((C @ Pm @ C.T)[0, 0] + r)
        P = (np.eye(3) - K_new @ C) @ Pm
        if np.all(np.abs(K_new - K) <= 1e-12 * np.abs(K_new)):
            K = K_new
            break
        K = K_new
    return float(K[0, 0]), float(K[1, 0]), float(K[2, 0])


@contextlib.contextmanager
def kalman_observer(q_d: float) -> Iterator[None]:
    """For the runs inside it, the luenberger observer's gains are the Kalman ones."""
    import sim.batch.experiment as ex
    from common.control import state_estimate as se
    base = ex.state_estimate_params

    def params(cfg: Config, dt: float) -> se.StateEstimateParams:
        p = base(cfg, dt)
        q = position_resolution_deg(cfg)
        l1, l2, l3 = kalman_gains(p.a22, p.a23, dt, q * q / 12.0, q_d)
        return se.StateEstimateParams(p.a22, p.a23, p.b2, l1, l2, l3, p.accel_bound)

    ex.state_estimate_params = params
    try:
        yield
    finally:
        ex.state_estimate_params = base


@contextlib.contextmanager
def force_fed_observer() -> Iterator[None]:
    """For the runs inside it, the state estimate is driven by u + F/k instead of u, F the
    estimator's force value after its last update at the last measurement (the lumped force,
    in the observer's convention M v̇ = k u − B v + d): the crate's side step with
    `se_force_fed` (common/core/src/side.rs)."""
    import sim.batch.experiment as ex
    ex.FORCE_FED_OBSERVER = True
    try:
        yield
    finally:
        ex.FORCE_FED_OBSERVER = False


def study_rows(study: str, overrides: list[str], values: tuple | None = None) -> list[dict]:
    """One row per grid value (the study's own grid unless `values`): its DOB and ASMADO
    metrics."""
    from sim.batch.experiment import run_batch
    key, grid, base = STUDIES[study]
    values = grid if values is None else values
    rows = []
    if study == "kalman":
        for q_d in values:
            cfgs = [load_config(None, [*base, *overrides, f"estimator.kind={k}"]) for k in KINDS]
            with kalman_observer(q_d):
                res = run_batch(cfgs)
            rows.append({"value": q_d, **{k: r.metrics for k, r in zip(KINDS, res)}})
        return rows
    cfgs = [load_config(None, [*base, *overrides, f"{key}={v}", f"estimator.kind={k}"])
            for v in values for k in KINDS]
    with force_fed_observer() if study == "fed" else contextlib.nullcontext():
        res = run_batch(cfgs)
    for i, v in enumerate(values):
        rows.append({"value": v, **{k: res[2 * i + j].metrics for j, k in enumerate(KINDS)}})
    return rows


def _triple(m: dict) -> str:
    return (f"{m['max_sync_error_deg']:.3g} / {m['force_estimation_error_rms']:.3g} / "
            f"{m['chattering']:.3g}")


def table(study: str, rows: list[dict]) -> str:
    key = STUDIES[study][0]
    out = [f"| {key} | DOB max sync / force-est RMS / chattering | ASMADO max sync / force-est "
           "RMS / chattering | ASMADO ÷ DOB (needs ≤ 0.5 / 1 / 1) | stable |",
           "| --- | --- | --- | --- | --- |"]
    for r in rows:
        d, a = r["dob"], r["asmado"]
        ratio = " / ".join(f"{a[k] / d[k]:.2f}" for k in
                           ("max_sync_error_deg", "force_estimation_error_rms", "chattering"))
        stable = "yes" if d["stable"] and a["stable"] else "no"
        v = r["value"]
        label = str(v) if isinstance(v, int) else f"{v:g}"
        out.append(f"| {label} | {_triple(d)} | {_triple(a)} | {ratio} | {stable} |")
    return "\n".join(out)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.description, ap.formatter_class = __doc__, argparse.RawDescriptionHelpFormatter
    ap.add_argument("study", choices=tuple(STUDIES))
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")


def run(args: argparse.Namespace) -> int:
    print(table(args.study, study_rows(args.study, args.overrides)))
    return 0
