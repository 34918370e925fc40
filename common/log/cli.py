"""`teleop log info FILE...`: what an MCAP log holds, in a few lines; of a master's and a
slave's log of one session, the offset between their clocks (`common.log.pair`)."""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from common.cli.helpers import fmt, print_json
from common.errors import LogError
from common.log.mcaplog import LogData, read_log
from common.log.pair import one_session, pair_offset, side_role

from common.control.side import PHASES as PHASE_NAMES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", metavar="FILE.mcap")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def info(path: str, d: LogData | None = None) -> dict:
    d = d if d is not None else read_log(path)
    out: dict = {"file": path, "complete": d.complete, "metadata": d.metadata.get("run", {}),
                 "log_time": "wall clock" if d.wall_clock else "CLOCK_MONOTONIC",
                 "versions": d.metadata.get("versions", {}), "topics": {}}
    first = min((msgs[0][0] for msgs in d.messages.values() if msgs), default=None)
    out["first_log_time_ns"] = first
    for topic, msgs in sorted(d.messages.items()):
        t = [m[0] for m in msgs]
        out["topics"][topic] = {"messages": len(msgs), "span_s": (t[-1] - t[0]) * 1e-9 if t else 0.0}
        if topic.endswith("/events"):
            out["events"] = [m[1] for m in msgs]
        if topic.endswith("/tick"):
            a = d.arrays(topic)
            age = a["remote_age_s"][np.isfinite(a["remote_age_s"])] * 1e3
            phase = a["phase"].astype(int)
            out["ticks"] = {
                "experiment_s": float(np.nanmax(a["t_s"])) if len(a["t_s"]) else 0.0,
                "remote_age_ms": {"p50": float(np.percentile(age, 50)), "p99": float(np.percentile(age, 99)),
                                  "max": float(age.max())} if len(age) else {},
                "ticks_per_phase": {PHASE_NAMES[i]: int(np.sum(phase == i)) for i in range(4)},
                "max_abs_u": float(np.nanmax(np.abs(a["u"]))),
            }
            if a["u"].ndim == 2:            # an arm: each joint's own summary
                out["ticks"]["joints"] = [_joint_summary(a, k) for k in range(a["u"].shape[1])]
    if "summary" in d.metadata:
        s = json.loads(d.metadata["summary"]["json"])
        out["loop"] = s.get("loop")
        out["stop_reason"] = s.get("stop_reason")
        lk = s.get("link") or {}
        out["link"] = {k: lk.get(k) for k in ("rx", "tx", "loss", "gaps", "rejections", "one_way_ms", "rtt_ms")}
    return out


def _finite_stats(v: np.ndarray) -> dict[str, float]:
    v = v[np.isfinite(v)]
    return {"min": float(v.min()), "max": float(v.max())} if len(v) else {}


def _joint_summary(a: dict[str, np.ndarray], k: int) -> dict:
    """One joint of an arm's tick log: the range of its position, its largest command and
    force value, and the ticks its command was saturated."""
    u, ur = a["u"][:, k], a["u_raw"][:, k]
    return {"joint": k, "x1_deg": _finite_stats(a["x1"][:, k]),
            "max_abs_u": float(np.nanmax(np.abs(u))) if len(u) else math.nan,
            "max_abs_u_f": float(np.nanmax(np.abs(a["u_f"][:, k]))) if len(u) else math.nan,
            "saturated_ticks": int(np.sum(np.abs(ur) > np.abs(u) + 1e-12))}


def clock_pairs(logs: list[LogData]) -> list[dict]:
    """For each master's log among `logs`, the slave's log of its session (`one_session`) and
    their clock offset (`pair_offset`), or why it cannot be said. With one master's and one
    slave's log that are not one session, that is said too."""
    by_role: dict[str, list[LogData]] = {"master": [], "slave": []}
    for d in logs:
        role = side_role(d)
        if role is not None:
            by_role[role].append(d)
    out = []
    for m in by_role["master"]:
        for s in by_role["slave"]:
            if one_session(m, s):
                try:
                    out.append(pair_offset(m, s))
                except LogError as err:
                    out.append({"master": m.path, "slave": s.path, "error": str(err)})
    if not out and len(by_role["master"]) == len(by_role["slave"]) == 1:
        out.append({"master": by_role["master"][0].path, "slave": by_role["slave"][0].path,
                    "error": "not one session (neither log names the other's link epoch)"})
    return out


def _say_offset(p: dict) -> str:
    if "error" in p:
        return f"clock offset {p['master']} − {p['slave']}: cannot be said: {p['error']}"
    exact = p["exact_offset_ms"]
    return (f"clock offset {p['master']} − {p['slave']}: {p['offset_ms']:+.3f} ms, estimated from "
            f"the link's stamps ({int(p['n_s2m'])} slave→master and {int(p['n_m2s'])} "
            f"master→slave packets; one-way delay {p['one_way_ms']:.3f} ms)"
            + (f"; one boot: {exact:+.3f} ms exactly" if exact is not None else ""))


def run(args: argparse.Namespace) -> int:
    logs = [read_log(f) for f in args.files]
    infos = [info(f, d) for f, d in zip(args.files, logs)]
    pairs = clock_pairs(logs) if len(logs) > 1 else []
    for pair in pairs:            # said in both logs' summaries
        for i in infos:
            if i["file"] in (pair["master"], pair["slave"]):
                i["clock_offset"] = pair
    if args.json:
        print_json(infos if len(infos) > 1 else infos[0])
        return 0
    for i in infos:
        md = i["metadata"]
        print(f"{i['file']}: {'complete' if i['complete'] else 'TRUNCATED (writer did not finish; readable up to its last chunk)'}")
        if md:
            print(f"  {md.get('role', '?')} on {md.get('host', '?')}, session {md.get('session', '?')}, "
                  f"estimator {md.get('estimator', '?')}, delay mode {md.get('delay_mode', '?')}, "
                  f"actuator {md.get('actuator', '?')}")
        if i["first_log_time_ns"] is not None:
            print("  log times: " + (
                "wall clock, from " + time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(
                    i["first_log_time_ns"] // 1_000_000_000))
                if i["log_time"] == "wall clock" else
                "CLOCK_MONOTONIC (a log from before wall-clock log times)"))
        for topic, t in i["topics"].items():
            print(f"  {topic:22s} {t['messages']:7d} messages over {t['span_s']:.2f} s")
        if "ticks" in i:
            tk = i["ticks"]
            age = tk["remote_age_ms"]
            print(f"  experiment {tk['experiment_s']:.2f} s; remote age p50/p99/max "
                  + (f"{age['p50']:.2f}/{age['p99']:.2f}/{age['max']:.2f} ms" if age else "n/a")
                  + "; ticks per phase " + ", ".join(f"{k} {v}" for k, v in tk["ticks_per_phase"].items()))
            for jt in tk.get("joints", []):
                xr = jt["x1_deg"]
                print(f"    joint {jt['joint']}: x1 " + (f"{xr['min']:.3f}..{xr['max']:.3f} deg"
                                                       if xr else "n/a")
                      + f", max |u| {fmt(jt['max_abs_u'])}, max |u_f| {fmt(jt['max_abs_u_f'])}, "
                        f"{jt['saturated_ticks']} saturated ticks")
        if i.get("loop"):
            lp = i["loop"]
            j = lp["period_jitter_us"]
            print(f"  loop: {lp['ticks']} ticks, period jitter p50/p99/max {fmt(j['p50'])}/{fmt(j['p99'])}/"
                  f"{fmt(j['max'])} µs, {lp['overruns']} overruns; stopped: {i.get('stop_reason')}")
        if i.get("link"):
            lk = i["link"]
            ow = lk.get("one_way_ms") or {}
            rej = ", ".join(f"{k} {v}" for k, v in (lk.get("rejections") or {}).items() if v)
            print(f"  link: rx {lk['rx']}, loss {fmt(lk['loss'] or 0.0)}, one-way p50/p99 "
                  f"{fmt(ow.get('p50', math.nan))}/{fmt(ow.get('p99', math.nan))} ms, "
                  f"rejections: {rej or 'none'}")
        for e in i.get("events", []):
            t = e.get("t_s")
            print(f"  event {'' if t is None else f't={t:.3f} s '}{e['kind']}: {e['detail']}")
    for pair in pairs:
        print(_say_offset(pair))
    return 0
