"""The spec's metrics, accumulated online over a batch of runs, or computed from traces.

Online accumulation keeps a 256-run batch in a few arrays instead of full traces (in the
control core, `common/core/src/batch.rs`). The same
formulas are used on traces read back from MCAP logs (`metrics_from_traces`).

- ``max_sync_error_deg``, ``rms_sync_error_deg``: of |x1(m) − x1(s)| (true positions).
- ``max_sync_error_comp_deg``, ``rms_sync_error_comp_deg``: the delay-compensated error, slave now
  against the master one nominal forward delay ago; equal to the raw one at zero delay.
- ``max_resultant_force``, ``rms_resultant_force``: of T_f(m) + T_f(s) (true forces).
- ``force_estimation_error_rms`` (both sides pooled), ``..._master``, ``..._slave``: of u_f − T_f.
- ``chattering``: Σ|u_f(s)[n] − u_f(s)[n−1]| / duration; ``chattering_hf_rms``: RMS of u_f(s)
  through a 2nd-order Butterworth high-pass at 50 Hz.
- ``stable``: no state left |x| ≤ 1 rad and every value stayed finite.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from common.control import batch as core

DEG_BOUND = 180.0 / math.pi   # 1 rad, in degrees
HP_CUTOFF_HZ = 50.0

METRIC_NAMES = (
    "max_sync_error_deg", "rms_sync_error_deg",
    "max_sync_error_comp_deg", "rms_sync_error_comp_deg",
    "max_resultant_force", "rms_resultant_force",
    "force_estimation_error_rms", "force_estimation_error_rms_master",
    "force_estimation_error_rms_slave",
    "chattering", "chattering_hf_rms", "stable",
)


def highpass_coeffs(fc: float, dt: float) -> tuple[float, float, float, float, float]:
    """2nd-order Butterworth high-pass by the bilinear transform: (b0, b1, b2, a1, a2)."""
    k = math.tan(math.pi * min(fc * dt, 0.49))
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    return norm, -2.0 * norm, norm, 2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm


class OnlineMetrics:
    """Accumulates the metrics of B runs one sample at a time, by the control core's running
    sums (`common/core/src/batch.rs`'s `Metrics`, the batch simulator's own)."""

    def __init__(self, batch: int, dt: float):
        self.dt = dt
        self._m = core.Metrics(batch, highpass_coeffs(HP_CUTOFF_HZ, dt))

    def add(self, xm, xs, xm_delayed, tm, ts, ufm, ufs) -> None:
        self._m.add(xm, xs, xm_delayed, tm, ts, ufm, ufs)

    def result(self) -> list[dict[str, Any]]:
        return metrics_of_totals(*self._m.totals(), self.dt)


def metrics_of_totals(n: int, totals: np.ndarray, dt: float) -> list[dict[str, Any]]:
    """Each run's metrics from the running sums over its `n` samples (rows
    `common.core.METRIC_TOTALS`, one column per run)."""
    t = dict(zip(core.METRIC_TOTALS, totals))
    n = max(n, 1)
    dur = n * dt
    out = []
    for i in range(totals.shape[1]):
        rm, rs = math.sqrt(t["ss_fe_m"][i] / n), math.sqrt(t["ss_fe_s"][i] / n)
        out.append({
            "max_sync_error_deg": float(t["max_sync"][i]),
            "rms_sync_error_deg": math.sqrt(t["ss_sync"][i] / n),
            "max_sync_error_comp_deg": float(t["max_comp"][i]),
            "rms_sync_error_comp_deg": math.sqrt(t["ss_comp"][i] / n),
            "max_resultant_force": float(t["max_res"][i]),
            "rms_resultant_force": math.sqrt(t["ss_res"][i] / n),
            "force_estimation_error_rms": math.sqrt((t["ss_fe_m"][i] + t["ss_fe_s"][i]) / (2 * n)),
            "force_estimation_error_rms_master": rm,
            "force_estimation_error_rms_slave": rs,
            "chattering": float(t["tv"][i] / dur),
            "chattering_hf_rms": math.sqrt(t["ss_hp"][i] / n),
            "stable": bool(t["alive"][i]),
        })
    return out


def metrics_from_traces(xm, xs, tm, ts, ufm, ufs, dt: float, xm_delayed=None) -> dict[str, Any]:
    """The metrics of one run from its sampled traces (1-D arrays of equal length).

    The same formulas as `OnlineMetrics`, vectorised; a run is cut where it first goes unstable.
    """
    xm, xs, tm, ts, ufm, ufs = (np.asarray(a, dtype=float) for a in (xm, xs, tm, ts, ufm, ufs))
    xmd = xm if xm_delayed is None else np.asarray(xm_delayed, dtype=float)
    with np.errstate(all="ignore"):
        ok = (np.abs(xm) <= DEG_BOUND) & (np.abs(xs) <= DEG_BOUND) & np.isfinite(ufm) & np.isfinite(ufs)
    n = len(xm)
    bad = np.flatnonzero(~ok)
    stop = int(bad[0]) if len(bad) else n
    z = lambda a: np.where(np.arange(n) < stop, a, 0.0)  # noqa: E731
    with np.errstate(all="ignore"):
        e, ec, r = z(np.abs(xm - xs)), z(np.abs(xmd - xs)), z(np.abs(tm + ts))
        fem, fes, u = z(ufm - tm), z(ufs - ts), z(ufs)
    nn = max(n, 1)
    b0, b1, b2, a1, a2 = highpass_coeffs(HP_CUTOFF_HZ, dt)
    x1 = x2 = y1 = y2 = 0.0
    ss_hp = 0.0
    for xv in u.tolist():
        y = b0 * xv + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
        x2, x1, y2, y1 = x1, xv, y1, y
        ss_hp += y * y
    mx = lambda a: float(a.max()) if n else 0.0  # noqa: E731
    return {
        "max_sync_error_deg": mx(e), "rms_sync_error_deg": math.sqrt(float(np.sum(e * e)) / nn),
        "max_sync_error_comp_deg": mx(ec), "rms_sync_error_comp_deg": math.sqrt(float(np.sum(ec * ec)) / nn),
        "max_resultant_force": mx(r), "rms_resultant_force": math.sqrt(float(np.sum(r * r)) / nn),
        "force_estimation_error_rms": math.sqrt(float(np.sum(fem * fem) + np.sum(fes * fes)) / (2 * nn)),
        "force_estimation_error_rms_master": math.sqrt(float(np.sum(fem * fem)) / nn),
        "force_estimation_error_rms_slave": math.sqrt(float(np.sum(fes * fes)) / nn),
        "chattering": float(np.sum(np.abs(np.diff(u)))) / (nn * dt),
        "chattering_hf_rms": math.sqrt(ss_hp / nn),
        "stable": stop == n,
    }
