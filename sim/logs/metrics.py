"""The spec's metrics from the two processes' MCAP logs.

The two logs are put on one time axis (`ALIGNMENTS`):

- ``clock``: their log times, exact when both come from one kernel (the same boot id: one host,
  or network namespaces of one host), where both go back to CLOCK_MONOTONIC
  (`common.log.pair.log_offset_ns`); from two hosts, their wall clocks as they were set;
- ``seq``: the slave's log times shifted by the clock offset `clock_offset` estimates from the
  packets each side used (NTP-like, assumes equal delays both ways); for two hosts;
- ``experiment``: their experiment times. Each side counts its own ticks, so the two drift apart
  by the difference of their overruns: a rough fallback.

``auto`` takes ``clock`` for one boot id, else ``seq``. Only the experiment window counts (from
coupling to `runtime.duration_s`). The slave's true state is interpolated at the master's ticks.

A side that drives a CAN motor logs x_true = nan (its driver does not know the truth); pass the
simulated drive's own trace (`teleop can simulate --trace`, channel /drive/truth) as `truth`, and its
true position, velocity, external force and operator target, interpolated at the side's tick
times (both logs' times on CLOCK_MONOTONIC: one host), stand in for the tick log's.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from common.errors import LogError
from common.log.pair import (  # noqa: F401  (the pair's clocks, used here and by replay)
    MIN_OFFSET_SAMPLES, clock_offset, log_offset_ns, same_boot, sender_ticks, sent_seqs,
    ticks_clock_offset)
from common.log.mcaplog import LogData, read_log

from sim.batch.metrics import metrics_from_traces


def load_pair(paths: list[str]) -> dict[str, LogData]:
    """The master's and the slave's logs among `paths` (a file may hold both, as sim logs do)."""
    out: dict[str, LogData] = {}
    for p in paths:
        d = read_log(p)
        for role in ("master", "slave"):
            if f"/{role}/tick" in d.messages:
                out.setdefault(role, d)
    return out


TRUTH_KEYS = (("x_true", "x"), ("v_true", "v"), ("f_ext_true", "f_ext"), ("x_h", "x_h"))


def with_truth(ticks: dict[str, np.ndarray], truth: LogData, wall_offset: int = 0
               ) -> dict[str, np.ndarray]:
    """The tick arrays with the true values of a simulated drive's trace at the tick times;
    `wall_offset`: the tick log's (`LogData.wall_offset_ns`)."""
    tr = truth.arrays("/drive/truth")
    if not tr:
        raise LogError(f"{truth.path!r} holds no /drive/truth trace of a simulated drive")
    out = dict(ticks)
    # the tick log's times on the trace's clock, in whole ns before the float
    t0 = int(tr["log_time_ns"][0])
    t = (ticks["log_time_ns"] + (truth.wall_offset_ns - wall_offset) - t0).astype(float)
    tt = (tr["log_time_ns"] - t0).astype(float)
    for tick_key, key in TRUTH_KEYS:
        out[tick_key] = np.interp(t, tt, tr[key])
    return out


def experiment_window(a: dict[str, np.ndarray], duration_s: float | None) -> np.ndarray:
    """The ticks of the experiment: from the coupling's first ramp-in (t_s ≥ 0) to
    `duration_s` (None or 0: to the end)."""
    ok = a["t_s"] >= 0
    if duration_s:
        ok &= a["t_s"] < duration_s - 1e-9
    return ok


ALIGNMENTS = ("auto", "clock", "seq", "experiment")


MAX_START_SHIFT = 1000          # samples: more between the sides' experiment clocks is not a link


def _held_samples(rx: dict[str, np.ndarray], tx: dict[str, np.ndarray], dt: float,
                  n_steps: int) -> np.ndarray:
    """For each of the receiver's experiment samples 0…n_steps−1, the sender's sample of the
    packet the receiver's tick used (−1: none, or one sent before the sender's experiment
    began). A sample the receiver's loop missed holds what it held before; one past its last
    tick, its last."""
    n_rx = np.round(rx["t_s"] / dt).astype(np.int64)
    sample_tx = np.where(tx["t_s"] >= 0, np.round(tx["t_s"] / dt), -1).astype(np.int64)
    tick, ok = sender_ticks(np.nan_to_num(rx["remote_seq"], nan=0.0).astype(np.int64), tx)
    k = np.where(ok, sample_tx[tick], -1)
    table = np.full(n_steps, -1, dtype=np.int64)
    ok = (n_rx >= 0) & (n_rx < n_steps)
    np.maximum.at(table, n_rx[ok], k[ok])
    return np.maximum.accumulate(table)


def measured_link(master: LogData, slave: LogData, dt: float, n_steps: int):
    """The link a pair's processes had, as the simulator takes one (`sim.batch.experiment.Link`): at
    each sample, the other side's sample each side used.

    Each side counts samples on its own experiment clock, and the slave's starts when the
    master's start reaches it, some samples later. The slave's samples are put on the master's
    by `start_shift`; a packet that then reads as used before it was sent (a tick that woke up
    late, a start shift that is not a whole number of samples) is used at its own sample. The
    slave's dynamics do not depend on its clock (its wall stands still), so the shift changes
    nothing but what it holds when."""
    from sim.batch.experiment import Link
    m, s = master.arrays("/master/tick"), slave.arrays("/slave/tick")
    if not m or not s:
        raise LogError("need the master's and the slave's ticks (/master/tick, /slave/tick)")
    span = n_steps + 2 * MAX_START_SHIFT
    raw_m2s, raw_s2m = _held_samples(s, m, dt, span), _held_samples(m, s, dt, span)
    try:
        offset_ns: float | None = log_offset_ns(master, slave)
    except LogError:
        offset_ns = None
    theta = start_shift(m, s, offset_ns, dt, raw_m2s[:n_steps], raw_s2m[:n_steps])
    # slave sample k is the simulator's sample k + θ (`Link.table` clips what is below −1)
    k = np.arange(n_steps) - theta
    m2s = np.where(k >= 0, raw_m2s[np.maximum(k, 0)], -1)
    s2m = np.where(raw_s2m[:n_steps] >= 0, raw_s2m[:n_steps] + theta, -1)
    return Link(m2s=m2s, s2m=s2m)


def _clock_origin_ns(ticks: dict[str, np.ndarray], dt: float) -> float | None:
    """When a side's experiment clock read 0, on its log clock: a tick's log time is its
    deadline, its t_s that deadline's count of periods since the start."""
    on = ticks["t_s"] >= 0
    if not on.any():
        return None
    return float(np.median(ticks["log_time_ns"][on] - np.round(ticks["t_s"][on] / dt) * dt * 1e9))


def start_shift(m: dict[str, np.ndarray], s: dict[str, np.ndarray], offset_ns: float | None,
                dt: float, raw_m2s: np.ndarray, raw_s2m: np.ndarray) -> int:
    """The whole number of samples θ by which the slave's experiment clock (ticks `s`) started
    after the master's (`m`): the nearest to the measured start on one log clock (`offset_ns`,
    the master's log clock minus the slave's: `log_offset_ns`), so
    each slave sample goes to the master sample nearest it in time. Without an offset, the θ
    that shares the median age of what each side used (`raw_m2s`, `raw_s2m`: held sample per
    sample, on each side's own clock) equally between the two directions."""
    n = np.arange(len(raw_m2s))
    age_m2s, age_s2m = (n - raw_m2s)[raw_m2s >= 0], (n - raw_s2m)[raw_s2m >= 0]
    if not len(age_m2s) or not len(age_s2m):
        raise LogError("no packet of one side was used by the other: no link to measure")
    om, os_ = _clock_origin_ns(m, dt), _clock_origin_ns(s, dt)
    if offset_ns is not None and om is not None and os_ is not None:
        theta = int(np.round((os_ + offset_ns - om) / (dt * 1e9)))
    else:
        theta = int(round((np.median(age_s2m) - np.median(age_m2s)) / 2))
    return max(-MAX_START_SHIFT, min(MAX_START_SHIFT, theta))


def measured_if_no_truth(ticks: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], bool]:
    """The tick arrays with the measured position and velocity (x1, x2) as x_true and v_true
    where the true ones are absent (all NaN: a motor's log, whose drive knows no truth), and
    whether that was done."""
    if ticks and "x_true" in ticks and len(ticks["x_true"]) and np.all(np.isnan(ticks["x_true"])):
        return dict(ticks, x_true=ticks["x1"], v_true=ticks["x2"]), True
    return ticks, False


def pair_traces(master: LogData, slave: LogData, duration_s: float | None = None,
                align: str = "auto", truth: dict[str, LogData] | None = None,
                measured: list[str] | None = None, joint: int | None = None
                ) -> dict[str, np.ndarray]:
    """Both sides' traces on the master's time; an arm's `joint` alone. With a list `measured`,
    a side without true states contributes its measured ones, and its role is appended to that
    list."""
    if align not in ALIGNMENTS:
        raise LogError(f"alignment {align!r} is not one of {', '.join(ALIGNMENTS)}")
    m = master.arrays("/master/tick", joint)
    s = slave.arrays("/slave/tick", joint)
    if not m or not s:
        raise LogError("need the master's and the slave's ticks (/master/tick, /slave/tick)")
    truth = truth or {}
    if "master" in truth:
        m = with_truth(m, truth["master"], master.wall_offset_ns)
    if "slave" in truth:
        s = with_truth(s, truth["slave"], slave.wall_offset_ns)
    if measured is not None:
        m, mm = measured_if_no_truth(m)
        s, sm = measured_if_no_truth(s)
        measured += [r for r, used in (("master", mm), ("slave", sm)) if used]
    mw, sw = experiment_window(m, duration_s), experiment_window(s, duration_s)
    if align == "auto":
        align = "clock" if same_boot(master, slave) else "seq"
    if align in ("clock", "seq"):
        if align == "seq":
            shift = int(round(clock_offset(master, slave)["offset_ms"] * 1e6))
        else:
            shift = int(log_offset_ns(master, slave)) if same_boot(master, slave) else 0
        t0 = int(m["log_time_ns"][0])          # whole ns first: wall-clock ns exceed a float's
        tm = (m["log_time_ns"][mw] - t0) * 1e-9
        ts = (s["log_time_ns"][sw] + shift - t0) * 1e-9
    else:
        tm, ts = m["t_s"][mw], s["t_s"][sw]
    keep = (tm >= ts[0]) & (tm <= ts[-1]) if len(tm) and len(ts) else np.zeros(len(tm), bool)
    if not keep.any():
        span = lambda t: f"{t[0]:.3f}-{t[-1]:.3f} s" if len(t) else "none"  # noqa: E731
        raise LogError(f"{master.path} and {slave.path} share no experiment time (master "
                       f"{span(tm)}, slave {span(ts)}, on the {align} axis): the sides' "
                       f"experiments did not overlap; run longer (--duration)")
    interp = lambda k: np.interp(tm[keep], ts, s[k][sw])  # noqa: E731
    return {
        "t": m["t_s"][mw][keep], "x_m": m["x_true"][mw][keep], "x_s": interp("x_true"),
        "f_m": m["f_ext_true"][mw][keep], "f_s": interp("f_ext_true"),
        "uf_m": m["u_f"][mw][keep], "uf_s": interp("u_f"),
        "v_m": m["v_true"][mw][keep], "x_h": m["x_h"][mw][keep],
        "sigma_m": m["sigma"][mw][keep], "sigma_s": interp("sigma"),
        "phihat_m": m["phi_hat"][mw][keep], "phihat_s": interp("phi_hat"),
        "age_m": m["remote_age_s"][mw][keep], "age_s": interp("remote_age_s"),
    }


def measured_delays(master: LogData, slave: LogData, duration_s: float | None = None) -> dict[str, Any]:
    """Age of the remote values each side used: p50/p99 per direction, in ms."""
    out = {}
    for role, d, direction in (("slave", slave, "m2s"), ("master", master, "s2m")):
        a = d.arrays(f"/{role}/tick")
        w = experiment_window(a, duration_s)
        age = a["remote_age_s"][w]
        age = age[np.isfinite(age)] * 1e3
        out[direction] = {"p50_ms": float(np.percentile(age, 50)) if len(age) else math.nan,
                          "p99_ms": float(np.percentile(age, 99)) if len(age) else math.nan,
                          "max_ms": float(age.max()) if len(age) else math.nan}
    return out


def log_joints(d: LogData) -> int:
    """How many joints the side of a log drives (its config's `joints`; 1 for older logs)."""
    try:
        return int(json.loads(d.metadata.get("config", {}).get("joints", "1")))
    except (TypeError, ValueError):
        return 1


def pair_metrics(paths: list[str], dt: float, duration_s: float | None = None,
                 align: str = "auto", truth: dict[str, str] | None = None,
                 joint: int | None = None) -> dict[str, Any]:
    """The spec's metrics of a two-process run; `align` is one of `ALIGNMENTS`; `truth`: role → a
    simulated drive's trace; `joint`: of an arm, that joint's."""
    logs = load_pair(paths)
    return logs_metrics(logs, dt, duration_s, align, truth, joint)


def logs_metrics(logs: dict[str, LogData], dt: float, duration_s: float | None = None,
                 align: str = "auto", truth: dict[str, str] | None = None,
                 joint: int | None = None) -> dict[str, Any]:
    """`pair_metrics` of logs already read (`load_pair`)."""
    paths = [d.path for d in logs.values()]
    if set(logs) != {"master", "slave"}:
        raise LogError(f"need both a master and a slave log; got {sorted(logs) or 'neither'} "
                       f"in {paths}")
    if align == "auto":
        align = "clock" if same_boot(logs["master"], logs["slave"]) else "seq"
    truths = {role: read_log(p) for role, p in (truth or {}).items()}
    # a side on a real (or truth-less simulated) motor logs no true state: its measured one
    measured: list[str] = []
    tr = pair_traces(logs["master"], logs["slave"], duration_s, align, truths, measured, joint)
    delays = measured_delays(logs["master"], logs["slave"], duration_s)
    d_fwd = int(round(delays["m2s"]["p50_ms"] * 1e-3 / dt)) if math.isfinite(delays["m2s"]["p50_ms"]) else 0
    xmd = np.concatenate([np.full(d_fwd, tr["x_m"][0]), tr["x_m"][:len(tr["x_m"]) - d_fwd]]) if d_fwd else None
    m = metrics_from_traces(tr["x_m"], tr["x_s"], tr["f_m"], tr["f_s"], tr["uf_m"], tr["uf_s"], dt,
                            xm_delayed=xmd)
    # chattering and the force-estimation error are properties of each side's own samples:
    # resampling the slave's u_f onto the master's ticks (a fraction of a period apart, which
    # depends on the alignment) would average a Nyquist oscillation away and mix in the
    # estimator's one-sample lag by that fraction
    own = {}
    for role in ("master", "slave"):
        a = logs[role].arrays(f"/{role}/tick", joint)
        if role in truths:
            a = with_truth(a, truths[role], logs[role].wall_offset_ns)
        w = experiment_window(a, duration_s)
        uf, fe = a["u_f"][w], a["f_ext_true"][w]
        z = np.zeros(len(uf))
        own[role] = metrics_from_traces(z, z, z, fe, z, uf, dt)
    m["chattering"] = own["slave"]["chattering"]
    m["chattering_hf_rms"] = own["slave"]["chattering_hf_rms"]
    rm = own["master"]["force_estimation_error_rms_slave"]
    rs = own["slave"]["force_estimation_error_rms_slave"]
    m["force_estimation_error_rms_master"], m["force_estimation_error_rms_slave"] = rm, rs
    m["force_estimation_error_rms"] = math.sqrt((rm * rm + rs * rs) / 2)
    m["one_way_delay_ms"] = delays
    return {"metrics": m, "traces": tr, "align": align, "measured_states": measured}
