"""A two-process run replayed in one process, on the timing its logs recorded.

`replay(logs)` takes the master's and the slave's tick logs of a run over simulated plants
(``actuator.kind = "sim"``) and runs both sides again with the same code the processes ran
(`common.control.side.side_step`, `sim.batch.actuator.SimActuator`, each side's configuration from its log's
metadata), in the order they ran: each tick after the deadlines its loop missed before it
(``missed``), with the remote packet it used (by the sender's sequence number, ``remote_seq``)
at the age it had. A side's steps depend only on its own earlier steps and the packets it used,
so any order in which every packet exists before it is used gives the same result: logs of two
hosts, whose clocks differ, replay as exactly. Nothing else can differ, so the replayed true states equal the logged ones
bit for bit; a difference means the processes did not run the code or the configuration the logs
say. With ``link="ideal"`` every tick uses the other side's packet of the previous deadline
instead (what the in-process simulator's one-sample exchange does), keeping the missed deadlines:
the error that remains is the loops' own stalls', the rest was the link's.

`timing(logs)` lists what the loops missed: per side the missed deadlines with their experiment
time, and the ticks whose remote sample was older than 1.5 periods.

``teleop log replay MASTER.mcap SLAVE.mcap`` prints both. It found, for instance, that the
once-a-second statistics tick stalled both loops for 3-4 ms (listed as a missed deadline every
1.00 s on each side).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from common.cli.helpers import print_json
from common.config import Config, from_flat, with_overrides
from common.errors import LogError
from common.log.mcaplog import LogData

from sim.logs.metrics import load_pair, log_offset_ns, sent_seqs

ROLES = ("master", "slave")
NO_TICK = -(10 ** 9)


def log_config(d: LogData) -> Config:
    """The resolved configuration a process logged (metadata ``config``: dotted key → JSON)."""
    flat = d.metadata.get("config")
    if not flat:
        raise LogError(f"{d.path!r} holds no 'config' metadata record (not a teleop side's log?)")
    return from_flat({key: json.loads(value) for key, value in flat.items()})


def _ticks(logs: dict[str, LogData]) -> dict[str, dict[str, np.ndarray]]:
    out = {}
    for role in ROLES:
        if role not in logs:
            raise LogError(f"no {role} tick log among the files given (need both sides' logs)")
        a = logs[role].arrays(f"/{role}/tick")
        if not a or not len(a["seq"]):
            raise LogError(f"{logs[role].path!r} holds no {role} ticks")
        out[role] = a
    return out


def _missed(a: dict[str, np.ndarray], dt: float) -> np.ndarray:
    """Deadlines missed before each tick: logged (``missed``), or from the experiment clock."""
    if "missed" in a:
        return np.nan_to_num(a["missed"]).astype(np.int64)
    t = a["t_s"]
    m = np.zeros(len(t), dtype=np.int64)
    both = (t[1:] >= 0) & (t[:-1] >= 0)
    m[1:][both] = np.maximum(0, np.round((t[1:] - t[:-1])[both] / dt).astype(np.int64) - 1)
    return m


def _slave_shift_ns(logs: dict[str, LogData]) -> int:
    """What to add to the slave's log times to put them on the master's clock: exact on one
    host (`common.log.pair.log_offset_ns`), else the offset the packets give."""
    return int(round(log_offset_ns(logs["master"], logs["slave"])))


def _deadlines(ticks: dict[str, dict[str, np.ndarray]], dt: float, shift_ns: int
               ) -> dict[str, np.ndarray]:
    """Each experiment tick's deadline number on one axis (the master's experiment clock; the
    slave's shifted by the two sides' start times), NO_TICK before the experiment."""
    m, s = ticks["master"], ticks["slave"]
    im, is_ = m["t_s"] >= 0, s["t_s"] >= 0
    if not im.any() or not is_.any():
        raise LogError("the logs hold no coupled experiment (the sides never heard each other)")
    start_ns = int(s["log_time_ns"][is_][0]) + shift_ns - int(m["log_time_ns"][im][0])
    off = int(round(start_ns * 1e-9 / dt))
    return {"master": np.where(im, np.round(m["t_s"] / dt), NO_TICK).astype(np.int64),
            "slave": np.where(is_, np.round(s["t_s"] / dt) + off, NO_TICK).astype(np.int64)}


def _order(ticks: dict[str, dict[str, np.ndarray]], tx: dict[str, np.ndarray], shift_ns: int
           ) -> list[tuple[str, int]]:
    """The ticks of both sides in an order that respects causality: by time (the slave's log
    times moved onto the master's clock), except that a tick waits until the packet it used
    has been produced. Where a side's log ends (a killed process) or lacks a record (a full
    log queue), the other side's ticks that used a packet not in it come last."""
    pos = {r: 0 for r in ROLES}
    n = {r: len(ticks[r]["seq"]) for r in ROLES}
    shift = {"master": 0, "slave": shift_ns}      # whole ns: wall-clock times exceed a float's 53 bits
    done = {r: 0 for r in ROLES}          # newest sequence number each side has produced
    order = []
    while pos["master"] < n["master"] or pos["slave"] < n["slave"]:
        cands = sorted((int(ticks[r]["log_time_ns"][pos[r]]) + shift[r], r)
                       for r in ROLES if pos[r] < n[r])
        for _, r in cands:
            other = "slave" if r == "master" else "master"
            q = int(ticks[r]["remote_seq"][pos[r]])
            if q <= done[other] or pos[other] >= n[other]:
                order.append((r, pos[r]))
                done[r] = int(tx[r][pos[r]])
                pos[r] += 1
                break
        else:
            # both wait on a packet: one is missing from a log; let the earlier one go on
            r = cands[0][1]
            order.append((r, pos[r]))
            done[r] = int(tx[r][pos[r]])
            pos[r] += 1
    return order


def replay(logs: dict[str, LogData], link: str = "logged", overrides: list[str] | tuple = ()
           ) -> dict[str, Any]:
    """Both sides re-run on the logged timing; returns the replayed true positions per side
    (one per tick of its log) and their largest difference from the logged ones. `overrides`
    (``KEY=VALUE``) change both sides' configuration: the same timing with, say, another
    estimator."""
    from common.control import side as sd

    from sim.batch.actuator import SimActuator
    from sim.logs.metrics import log_joints
    from master_side.role import MASTER
    from slave_side.role import SLAVE
    ROLE_OF = {MASTER.name: MASTER, SLAVE.name: SLAVE}
    n = max(log_joints(d) for d in logs.values())
    if n > 1:
        raise LogError(f"the logs are of an arm of {n} joints: replay runs single-joint pairs only")

    if link not in ("logged", "ideal"):
        raise ValueError(f"link must be 'logged' or 'ideal', not {link!r}")
    ticks = _ticks(logs)
    cfgs = {r: with_overrides(log_config(logs[r]), list(overrides)) for r in ROLES}
    for r in ROLES:
        if cfgs[r].actuator.kind != "sim":
            raise LogError(f"{logs[r].path!r}: a replay needs a run over simulated plants; this "
                           f"{r} drove actuator.kind = {cfgs[r].actuator.kind!r}")
    dt = cfgs["master"].runtime.period_s
    tx = {r: sent_seqs(ticks[r]) for r in ROLES}
    missed = {r: _missed(ticks[r], dt) for r in ROLES}
    shift_ns = _slave_shift_ns(logs)
    dl = _deadlines(ticks, dt, shift_ns)
    # for the ideal link: the sequence number each side published at each deadline
    sent_at = {}
    for r in ROLES:
        sel = dl[r] != NO_TICK
        sent_at[r] = (dl[r][sel], tx[r][sel])
    params = {r: sd.side_params(cfgs[r], ROLE_OF[r]) for r in ROLES}
    acts = {r: SimActuator(cfgs[r], r) for r in ROLES}
    states = {}
    for r in ROLES:
        acts[r].enable()
        fb = acts[r].read()
        states[r] = sd.side_init(params[r], fb.position, fb.velocity)
    packets: dict[str, dict[int, Any]] = {r: {} for r in ROLES}
    x_true = {r: np.full(len(ticks[r]["seq"]), np.nan) for r in ROLES}
    started = {r: False for r in ROLES}
    stopped: dict[str, Any] = {}
    fallbacks = 0
    for r, i in _order(ticks, tx, shift_ns):
        if r in stopped:
            continue
        a, other = ticks[r], ("slave" if r == "master" else "master")
        act = acts[r]
        if missed[r][i] > 0:
            act.skipped(int(missed[r][i]))
        fb = act.read()
        x_true[r][i] = act.truth()["x"]
        q, age = int(a["remote_seq"][i]), float(a["remote_age_s"][i])
        if link == "ideal" and dl[r][i] != NO_TICK and q > 0:
            at, seqs = sent_at[other]
            j = int(np.searchsorted(at, dl[r][i])) - 1      # the other's newest earlier deadline
            if j >= 0 and int(seqs[j]) in packets[other]:
                q = int(seqs[j])
                age = (dl[r][i] - at[j]) * dt
            else:
                fallbacks += 1          # not produced yet in this order: the logged one
        remote = packets[other].get(q) if q > 0 else None
        if q > 0 and remote is None:
            # the other's log lacks it (ended, or a dropped record): this side cannot go on
            stopped[r] = {"tick": i, "t_s": float(a["t_s"][i]), "missing_packet": q,
                          "ticks_left": len(a["seq"]) - i}
            continue
        states[r], out = sd.side_step(params[r], states[r], fb.position, fb.velocity, remote,
                                      age if remote is not None else None, int(missed[r][i]))
        act.command(out.u)
        packets[r][int(tx[r][i])] = out.packet
        if out.event == sd.Event.PEER_HEARD and not started[r]:
            started[r] = True
            act.start_experiment()
    diff = {r: float(np.nanmax(np.abs(x_true[r] - ticks[r]["x_true"]))) for r in ROLES}
    return {"x_true": x_true, "max_abs_diff_deg": diff, "ticks": ticks, "deadlines": dl,
            "stopped": stopped, "ideal_fallbacks": fallbacks}


def sync_error(ticks: dict[str, dict[str, np.ndarray]], dl: dict[str, np.ndarray],
               x: dict[str, np.ndarray], n_max: int | None = None) -> dict[str, float]:
    """Max and RMS |x_m − x_s| (deg) over the deadlines both sides ran (their true states at
    the same deadline, no interpolation), the first `n_max` of the experiment if given."""
    n = int(max(dl["master"].max(), dl["slave"].max())) + 1
    n = n if n_max is None else min(n, n_max)
    grid = {}
    for r in ROLES:
        g = np.full(n, np.nan)
        sel = dl[r] >= 0
        sel &= dl[r] < n
        g[dl[r][sel]] = x[r][sel]
        grid[r] = g
    e = np.abs(grid["master"] - grid["slave"])
    e = e[np.isfinite(e)]
    return {"max_deg": float(e.max()) if len(e) else float("nan"),
            "rms_deg": float(np.sqrt(np.mean(e ** 2))) if len(e) else float("nan"), "n": int(len(e))}


def timing(logs: dict[str, LogData], longest: int = 8) -> dict[str, Any]:
    """What each loop missed (deadlines, when) and how often its remote sample was stale."""
    ticks = _ticks(logs)
    dt = log_config(logs["master"]).runtime.period_s
    out = {}
    for r in ROLES:
        a = ticks[r]
        m = _missed(a, dt)
        exp = a["t_s"] >= 0
        idx = np.flatnonzero((m > 0) & exp)
        stalls = sorted(((int(m[i]), round(float(a["t_s"][i]), 3)) for i in idx), reverse=True)
        age = a["remote_age_s"][exp]
        age = age[np.isfinite(age)]
        out[r] = {"missed_deadlines": int(m[exp].sum()), "stalls": len(idx),
                  "longest": [{"missed": k, "t_s": t} for k, t in stalls[:longest]],
                  "stale_remote_ticks": int(np.sum(age > 1.5 * dt)),
                  "ticks": int(exp.sum())}
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs=2, metavar="LOG", help="the master's and the slave's MCAP logs")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="replay with this configuration change on both sides (repeatable), "
                        "e.g. estimator.kind=dob: the same timing, another estimator")
    p.add_argument("--json", action="store_true", help="machine-readable output")


def check(logs: dict[str, LogData], overrides: list[str] | tuple = ()) -> dict[str, Any]:
    """The replay on the logged timing and with an ideal link, against the run (JSON-able):
    whether the true states came out identical, the three sync errors over the experiment
    window, the loops' missed deadlines, and where a cut log stopped the replay."""
    logged = replay(logs, "logged", overrides)
    ideal = replay(logs, "ideal", overrides)
    ticks, dl = logged["ticks"], logged["deadlines"]
    rt = log_config(logs["master"]).runtime
    n_max = int(round(rt.duration_s / rt.period_s)) if rt.duration_s > 0 else None
    diff = logged["max_abs_diff_deg"]
    return {
        "identical": all(v == 0.0 for v in diff.values()) and not logged["stopped"],
        "max_abs_diff_deg": diff,
        "sync_error": {"logged": sync_error(ticks, dl, {r: ticks[r]["x_true"] for r in ROLES}, n_max),
                       "replayed": sync_error(ticks, dl, logged["x_true"], n_max),
                       "ideal_link": sync_error(ticks, dl, ideal["x_true"], n_max)},
        "timing": timing(logs),
        "stopped": logged["stopped"],
        "ideal_link_fallbacks": ideal["ideal_fallbacks"],
    }


def run(args: argparse.Namespace) -> int:
    result = check(load_pair(list(args.files)), args.overrides)
    d = result["max_abs_diff_deg"]
    same = all(v == 0.0 for v in d.values())
    # a difference is the finding when the configuration was changed on purpose
    status = 0 if same or args.overrides else 1
    if args.json:
        print_json(result)
        return status
    what = f" with {', '.join(args.overrides)}" if args.overrides else ""
    print(f"replayed on the logged timing{what}: true positions "
          f"{'identical to' if same else 'differ from'} the logs (max |difference| master "
          f"{d['master']:.3g}, slave {d['slave']:.3g} deg)")
    for r, st in result["stopped"].items():
        print(f"{r}: replayed up to its tick {st['tick']} (t = {st['t_s']:.3f} s): it used packet "
              f"{st['missing_packet']}, which the other log lacks (it ended there, or dropped "
              f"records); {st['ticks_left']} ticks not replayed")
    se = result["sync_error"]
    print(f"max/RMS sync error: run {se['logged']['max_deg']:.5f}/{se['logged']['rms_deg']:.5f} deg, "
          f"replay {se['replayed']['max_deg']:.5f}/{se['replayed']['rms_deg']:.5f}, with an ideal "
          f"one-sample link (same missed deadlines) {se['ideal_link']['max_deg']:.5f}/"
          f"{se['ideal_link']['rms_deg']:.5f}")
    for r, t in result["timing"].items():
        worst = ", ".join(f"{s['missed']} at {s['t_s']:.3f} s" for s in t["longest"]) or "none"
        print(f"{r}: {t['missed_deadlines']} deadlines missed in {t['stalls']} stalls over "
              f"{t['ticks']} ticks (longest: {worst}); remote sample older than 1.5 periods on "
              f"{t['stale_remote_ticks']} ticks")
    return status
