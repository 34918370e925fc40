"""PNG plots: one run (the paper's Fig. 8 panels), the comparison (Fig. 9), sweep heat maps."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_run(tr: dict[str, np.ndarray], path: str | Path, title: str = "") -> Path:
    """Positions, forces (true and estimated), sync error, σ and φ̂ of both sides."""
    plt = _plt()
    t = tr["t"]
    fig, ax = plt.subplots(5, 1, figsize=(9, 12), sharex=True)
    ax[0].plot(t, tr["x_m"], label="x1(m) master")
    ax[0].plot(t, tr["x_s"], "--", label="x1(s) slave")
    if "x_h" in tr:
        ax[0].plot(t, tr["x_h"], ":", color="grey", label="x_h operator target")
    ax[0].set_ylabel("position (deg)")
    ax[1].plot(t, tr["f_m"], label="T_f(m) true")
    ax[1].plot(t, tr["uf_m"], "--", label="u_f(m) estimate")
    ax[1].plot(t, tr["f_s"], label="T_f(s) true")
    ax[1].plot(t, tr["uf_s"], "--", label="u_f(s) estimate")
    ax[1].plot(t, tr["f_m"] + tr["f_s"], color="black", lw=0.8, label="T_f(m)+T_f(s)")
    ax[1].set_ylabel("force")
    ax[2].plot(t, tr["x_m"] - tr["x_s"], color="C3")
    ax[2].set_ylabel("x1(m) − x1(s) (deg)")
    ax[3].plot(t, tr["sigma_m"], label="σ(m)")
    ax[3].plot(t, tr["sigma_s"], label="σ(s)")
    ax[3].set_ylabel("σ")
    ax[4].plot(t, tr["phihat_m"], label="φ̂(m)")
    ax[4].plot(t, tr["phihat_s"], label="φ̂(s)")
    ax[4].set_ylabel("φ̂")
    ax[4].set_xlabel("time (s)")
    for a in ax:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="upper right", fontsize=8)
    fig.suptitle(title or "bilateral run")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


PLOT_JOINTS = 4               # panel rows of an arm's plot: its first joints


def plot_joints(traces: list[dict[str, np.ndarray]], path: str | Path, title: str = "",
                most: int = PLOT_JOINTS) -> Path:
    """An arm's run, a panel row per joint (the first `most`): positions and operator target,
    true and estimated forces, and the sync error."""
    plt = _plt()
    rows = traces[:most]
    fig, ax = plt.subplots(len(rows), 3, figsize=(14, 2.6 * len(rows) + 0.6), sharex=True,
                           squeeze=False)
    for k, tr in enumerate(rows):
        t = tr["t"]
        a0, a1, a2 = ax[k]
        a0.plot(t, tr["x_m"], label="x1(m)")
        a0.plot(t, tr["x_s"], "--", label="x1(s)")
        if "x_h" in tr:
            a0.plot(t, tr["x_h"], ":", color="grey", label="x_h")
        a0.set_ylabel(f"joint {k}\nposition (deg)")
        a1.plot(t, tr["f_m"], label="T_f(m)")
        a1.plot(t, tr["uf_m"], "--", label="u_f(m)")
        a1.plot(t, tr["f_s"], label="T_f(s)")
        a1.plot(t, tr["uf_s"], "--", label="u_f(s)")
        a1.set_ylabel("force")
        a2.plot(t, tr["x_m"] - tr["x_s"], color="C3")
        a2.set_ylabel("x1(m) − x1(s) (deg)")
        for a in ax[k]:
            a.grid(alpha=0.3)
            if k == 0 and a.get_legend_handles_labels()[0]:
                a.legend(loc="upper right", fontsize=7)
    for a in ax[-1]:
        a.set_xlabel("time (s)")
    shown = f" (joints 0-{len(rows) - 1} of {len(traces)})" if len(traces) > len(rows) else ""
    fig.suptitle((title or "an arm's run") + shown)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_compare(traces: dict[str, dict[str, np.ndarray]], path: str | Path) -> Path:
    """Fig. 9: synchronisation error and resultant force of each estimator."""
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for name, tr in traces.items():
        ax[0].plot(tr["t"], tr["x_m"] - tr["x_s"], lw=0.9, label=name.upper())
        ax[1].plot(tr["t"], tr["f_m"] + tr["f_s"], lw=0.9, label=name.upper())
    ax[0].set_ylabel("x1(m) − x1(s) (deg)")
    ax[0].set_title("(a) position synchronisation error")
    ax[1].set_ylabel("T_f(m) + T_f(s)")
    ax[1].set_title("(b) resultant force")
    ax[1].set_xlabel("time (s)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_heatmaps(rows: list[dict[str, Any]], axes: Sequence[str], metrics: Sequence[str],
                  path: str | Path, log_metrics: Sequence[str] = ()) -> Path:
    """One heat map per metric and per combination of the grid keys beyond the first two.

    `rows` hold the grid keys and the metrics of each run; `axes` are the grid keys in order:
    rows of each map are `axes[0]`, columns `axes[1]`, further keys make separate panels.
    """
    plt = _plt()
    ykey = axes[0]
    xkey = axes[1] if len(axes) > 1 else None
    rest = list(axes[2:])
    yvals = list(dict.fromkeys(r[ykey] for r in rows))
    xvals = list(dict.fromkeys(r[xkey] for r in rows)) if xkey else [""]
    facets = list(dict.fromkeys(tuple(r[k] for k in rest) for r in rows)) or [()]
    fig, axs = plt.subplots(len(metrics), len(facets),
                            figsize=(3.2 * len(facets) + 1.5, 2.6 * len(metrics) + 0.8),
                            squeeze=False)
    for mi, metric in enumerate(metrics):
        vals_all = [float(r[metric]) for r in rows if np.isfinite(float(r[metric]))]
        vmin = min(vals_all) if vals_all else 0.0
        vmax = max(vals_all) if vals_all else 1.0
        if metric == "stable":
            vmin, vmax = 0.0, 1.0
        use_log = metric in log_metrics and vmin > 0
        for fi, facet in enumerate(facets):
            grid = np.full((len(yvals), len(xvals)), np.nan)
            for r in rows:
                if tuple(r[k] for k in rest) != facet:
                    continue
                grid[yvals.index(r[ykey]), xvals.index(r[xkey]) if xkey else 0] = float(r[metric])
            a = axs[mi][fi]
            if use_log:
                from matplotlib.colors import LogNorm
                im = a.imshow(grid, aspect="auto", cmap="viridis", norm=LogNorm(vmin, vmax))
            else:
                im = a.imshow(grid, aspect="auto", cmap="RdYlGn" if metric == "stable" else "viridis",
                              vmin=vmin, vmax=vmax)
            for (i, j), v in np.ndenumerate(grid):
                if np.isfinite(v):
                    txt = ("ok" if v else "X") if metric == "stable" else f"{v:.3g}"
                    a.text(j, i, txt, ha="center", va="center", fontsize=7,
                           color="white" if metric != "stable" else "black")
            a.set_yticks(range(len(yvals)), [str(v) for v in yvals], fontsize=7)
            a.set_xticks(range(len(xvals)), [str(v) for v in xvals], fontsize=7)
            a.set_ylabel(ykey, fontsize=8)
            if xkey:
                a.set_xlabel(xkey, fontsize=8)
            ftitle = ", ".join(f"{k}={v}" for k, v in zip(rest, facet))
            a.set_title(f"{metric}" + (f"\n{ftitle}" if ftitle else ""), fontsize=8)
            fig.colorbar(im, ax=a, fraction=0.046)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
