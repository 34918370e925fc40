"""The spec's metrics from the two processes' MCAP logs.

The two logs are put on one time axis (`ALIGNMENTS`):

- ``clock``: their log times (CLOCK_MONOTONIC), exact when both come from one kernel (the same
  boot id: one host, or network namespaces of one host);
- ``seq``: the slave's log times shifted by the clock offset `clock_offset` estimates from the
  packets each side used (NTP-like, assumes equal delays both ways); for two hosts;
- ``experiment``: their experiment times. Each side counts its own ticks, so the two drift apart
  by the difference of their overruns: a rough fallback.

``auto`` takes ``clock`` for one boot id, else ``seq``. Only the experiment window counts (from
coupling to `runtime.duration_s`). The slave's true state is interpolated at the master's ticks.

A side that drives a CAN motor logs x_true = nan (its driver does not know the truth); pass the
simulated drive's own trace (`sim.can_motor` --trace, channel /drive/truth) as `truth`, and its
true position, velocity, external force and operator target, interpolated at the side's tick
log times (CLOCK_MONOTONIC on one host), stand in for the tick log's.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from common.errors import LogError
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


def with_truth(ticks: dict[str, np.ndarray], truth: LogData) -> dict[str, np.ndarray]:
    """The tick arrays with the true values of a simulated drive's trace at the tick times."""
    tr = truth.arrays("/drive/truth")
    if not tr:
        raise LogError(f"{truth.path!r} holds no /drive/truth trace of a simulated drive")
    out = dict(ticks)
    t = ticks["log_time_ns"].astype(float)
    tt = tr["log_time_ns"].astype(float)
    for tick_key, key in TRUTH_KEYS:
        out[tick_key] = np.interp(t, tt, tr[key])
    return out


def _window(a: dict[str, np.ndarray], duration_s: float | None) -> np.ndarray:
    ok = a["t_s"] >= 0
    if duration_s:
        ok &= a["t_s"] < duration_s - 1e-9
    return ok


ALIGNMENTS = ("auto", "clock", "seq", "experiment")
MIN_OFFSET_SAMPLES = 16


def same_boot(master: LogData, slave: LogData) -> bool:
    """Both logs were written under one kernel, so their CLOCK_MONOTONIC log times compare."""
    bm = master.metadata.get("run", {}).get("boot_id")
    return bool(bm) and bm == slave.metadata.get("run", {}).get("boot_id")


def sent_seqs(ticks: dict[str, np.ndarray]) -> np.ndarray:
    """The link sequence number each tick published: logged (``tx_seq``), or for logs from
    before it the tick count + 1 (links count from 1, ticks from 0)."""
    if "tx_seq" in ticks:
        return np.nan_to_num(ticks["tx_seq"]).astype(np.int64)
    return ticks["seq"].astype(np.int64) + 1


def _sender_ticks(seqs: np.ndarray, tx: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """For each sequence number in `seqs`, the index of the sender's tick that published it
    (`sent_seqs`), and whether one did (0, none held, never matches)."""
    sent_seq = sent_seqs(tx)
    order = np.argsort(sent_seq)
    sorted_seq = sent_seq[order]
    idx = np.minimum(np.searchsorted(sorted_seq, seqs), len(sorted_seq) - 1)
    return order[idx], (sorted_seq[idx] == seqs) & (seqs > 0)


def _first_use(rx: dict[str, np.ndarray], tx: dict[str, np.ndarray]) -> np.ndarray:
    """For each remote packet `rx` first used: (its log time) − (the sender's log time of it), ns.

    A tick's published sequence number is `sent_seqs`'. The newest delivered packet
    (`newest_seq`, logs since the playout buffer) times the link; the one used (`remote_seq`)
    may be held back a tick by the buffer."""
    rseq = rx.get("newest_seq", rx["remote_seq"])
    new = np.flatnonzero((rseq > 0) & np.concatenate([[True], np.diff(rseq) > 0]))
    tick, ok = _sender_ticks(rseq[new].astype(np.int64), tx)
    return (rx["log_time_ns"][new][ok] - tx["log_time_ns"][tick[ok]]).astype(float)


MAX_START_SHIFT = 1000          # samples: more between the sides' experiment clocks is not a link


def _held_samples(rx: dict[str, np.ndarray], tx: dict[str, np.ndarray], dt: float,
                  n_steps: int) -> np.ndarray:
    """For each of the receiver's experiment samples 0…n_steps−1, the sender's sample of the
    packet the receiver's tick used (−1: none, or one sent before the sender's experiment
    began). A sample the receiver's loop missed holds what it held before; one past its last
    tick, its last."""
    n_rx = np.round(rx["t_s"] / dt).astype(np.int64)
    sample_tx = np.where(tx["t_s"] >= 0, np.round(tx["t_s"] / dt), -1).astype(np.int64)
    tick, ok = _sender_ticks(np.nan_to_num(rx["remote_seq"], nan=0.0).astype(np.int64), tx)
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
        offset_ns: float | None = 0.0 if same_boot(master, slave) else \
            _clock_offset(m, s)["offset_ms"] * 1e6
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
    the master's log clock minus the slave's: 0 on one boot, across hosts `clock_offset`'s), so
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


def clock_offset(master: LogData, slave: LogData) -> dict[str, float]:
    """The master's log clock minus the slave's, estimated from the logs alone.

    Master-side first use of a slave packet minus its send time is d_s2m + θ; slave-side, d_m2s
    − θ (each plus up to one period of waiting for the next tick). With equal delays both ways
    θ is half the difference of their medians, and the one-way delay half their sum."""
    return _clock_offset(master.arrays("/master/tick"), slave.arrays("/slave/tick"))


def _clock_offset(m: dict[str, np.ndarray], s: dict[str, np.ndarray]) -> dict[str, float]:
    """`clock_offset` of tick arrays already read."""
    a, b = _first_use(m, s), _first_use(s, m)
    if len(a) < MIN_OFFSET_SAMPLES or len(b) < MIN_OFFSET_SAMPLES:
        raise LogError(f"too few packets matched between the logs to estimate their clock offset "
                       f"({len(a)} slave→master, {len(b)} master→slave; need "
                       f"{MIN_OFFSET_SAMPLES} each)")
    am, bm = float(np.median(a)), float(np.median(b))
    return {"offset_ms": (am - bm) / 2e6, "one_way_ms": (am + bm) / 2e6,
            "n_s2m": float(len(a)), "n_m2s": float(len(b))}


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
        m = with_truth(m, truth["master"])
    if "slave" in truth:
        s = with_truth(s, truth["slave"])
    if measured is not None:
        m, mm = measured_if_no_truth(m)
        s, sm = measured_if_no_truth(s)
        measured += [r for r, used in (("master", mm), ("slave", sm)) if used]
    mw, sw = _window(m, duration_s), _window(s, duration_s)
    if align == "auto":
        align = "clock" if same_boot(master, slave) else "seq"
    if align in ("clock", "seq"):
        shift = clock_offset(master, slave)["offset_ms"] * 1e-3 if align == "seq" else 0.0
        tm = m["log_time_ns"][mw] * 1e-9
        ts = s["log_time_ns"][sw] * 1e-9 + shift
    else:
        tm, ts = m["t_s"][mw], s["t_s"][sw]
    keep = (tm >= ts[0]) & (tm <= ts[-1])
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
        w = _window(a, duration_s)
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
            a = with_truth(a, truths[role])
        w = _window(a, duration_s)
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
