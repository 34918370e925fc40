"""A master's and a slave's log of one session: which logs pair, and the offset of their clocks.

Sessions: every process draws a fresh link epoch at start (`transport.wire.new_epoch`) and its
link follows the other side's; a log records its own epoch and the peer's in its link
statistics (``epoch``, ``peer_epoch``: each second and in the summary) and each peer epoch it
authenticated in its events. A master log and a slave log are one session when each names the
other's epoch (`one_session`); the session name (``link.session``, "default" unless set) says
nothing of which run a log is of.

Clocks: a log's times are its writer's wall clock (`common.log.mcaplog`), or CLOCK_MONOTONIC in logs
from before. Two logs written under one kernel (the same boot id: one host, or network
namespaces of one host) compare exactly on CLOCK_MONOTONIC, which each log's ``clock`` record
gives back (`LogData.monotonic_ns`). Across hosts the offset is estimated from the link's stamps:
each side logs the sequence number it sent on each tick and the newest one it had received, so
the first tick that had a packet, minus the sender's tick that sent it, is one delay plus the
offset in one direction and one delay minus it in the other (`clock_offset`).
"""

from __future__ import annotations

import json
import re
from typing import Any

import numpy as np

from common.errors import LogError
from common.log.mcaplog import LogData

MIN_OFFSET_SAMPLES = 16
_EPOCH_IN_EVENT = re.compile(r"\bepoch (0x[0-9a-f]+)\b")


def side_role(d: LogData) -> str | None:
    """Whose log `d` is: "master" or "slave" by its tick channel (None: neither, or both as a
    simulator's log holds)."""
    roles = [r for r in ("master", "slave") if f"/{r}/tick" in d.messages]
    return roles[0] if len(roles) == 1 else None


def epochs(d: LogData, role: str) -> tuple[set[int], set[int]]:
    """The link epochs a side's log names: its own, and its peer's (every one it followed)."""
    own: set[int] = set()
    peer: set[int] = set()
    stats = [m for _, m in d.messages.get(f"/{role}/link", [])]
    if "summary" in d.metadata:
        try:
            stats.append(json.loads(d.metadata["summary"]["json"]).get("link") or {})
        except (KeyError, ValueError):
            pass
    for m in stats:
        for key, into in (("epoch", own), ("peer_epoch", peer)):
            v = m.get(key)
            if isinstance(v, int) and v > 0:
                into.add(v)
    for _, e in d.messages.get(f"/{role}/events", []):
        if e.get("kind") in ("peer authenticated", "peer restarted"):
            found = _EPOCH_IN_EVENT.search(str(e.get("detail", "")))
            if found:
                peer.add(int(found.group(1), 16))
    return own, peer


def one_session(master: LogData, slave: LogData) -> bool:
    """Whether a master's and a slave's log are of one session: each names the other's epoch."""
    m_own, m_peer = epochs(master, "master")
    s_own, s_peer = epochs(slave, "slave")
    return bool(m_own & s_peer) and bool(s_own & m_peer)


def same_boot(master: LogData, slave: LogData) -> bool:
    """Both logs were written under one kernel, so their CLOCK_MONOTONIC times compare."""
    bm = master.metadata.get("run", {}).get("boot_id")
    return bool(bm) and bm == slave.metadata.get("run", {}).get("boot_id")


def sent_seqs(ticks: dict[str, np.ndarray]) -> np.ndarray:
    """The link sequence number each tick published: logged (``tx_seq``), or for logs from
    before it the tick count + 1 (links count from 1, ticks from 0)."""
    if "tx_seq" in ticks:
        return np.nan_to_num(ticks["tx_seq"]).astype(np.int64)
    return ticks["seq"].astype(np.int64) + 1


def sender_ticks(seqs: np.ndarray, tx: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """For each sequence number in `seqs`, the index of the sender's tick that published it
    (`sent_seqs`), and whether one did (0, none held, never matches)."""
    sent_seq = sent_seqs(tx)
    order = np.argsort(sent_seq)
    sorted_seq = sent_seq[order]
    idx = np.minimum(np.searchsorted(sorted_seq, seqs), len(sorted_seq) - 1)
    return order[idx], (sorted_seq[idx] == seqs) & (seqs > 0)


def first_use(rx: dict[str, np.ndarray], tx: dict[str, np.ndarray]) -> np.ndarray:
    """For each remote packet `rx` first used: (its log time) − (the sender's log time of it), ns.

    A tick's published sequence number is `sent_seqs`'. The newest delivered packet
    (`newest_seq`, logs since the playout buffer) times the link; the one used (`remote_seq`)
    may be held back a tick by the buffer."""
    rseq = rx.get("newest_seq", rx["remote_seq"])
    new = np.flatnonzero((rseq > 0) & np.concatenate([[True], np.diff(rseq) > 0]))
    tick, ok = sender_ticks(rseq[new].astype(np.int64), tx)
    return (rx["log_time_ns"][new][ok] - tx["log_time_ns"][tick[ok]]).astype(float)


def clock_offset(master: LogData, slave: LogData) -> dict[str, float]:
    """The master's log clock minus the slave's, estimated from the logs alone.

    Master-side first use of a slave packet minus its send time is d_s2m + θ; slave-side, d_m2s
    − θ (each plus up to one period of waiting for the next tick). With equal delays both ways
    θ is half the difference of their medians, and the one-way delay half their sum."""
    return ticks_clock_offset(master.arrays("/master/tick"), slave.arrays("/slave/tick"))


def ticks_clock_offset(m: dict[str, np.ndarray], s: dict[str, np.ndarray]) -> dict[str, float]:
    """`clock_offset` of tick arrays already read."""
    if not m or not s:
        raise LogError("need the master's and the slave's ticks (/master/tick, /slave/tick)")
    a, b = first_use(m, s), first_use(s, m)
    if len(a) < MIN_OFFSET_SAMPLES or len(b) < MIN_OFFSET_SAMPLES:
        raise LogError(f"too few packets matched between the logs to estimate their clock offset "
                       f"({len(a)} slave→master, {len(b)} master→slave; need "
                       f"{MIN_OFFSET_SAMPLES} each)")
    am, bm = float(np.median(a)), float(np.median(b))
    return {"offset_ms": (am - bm) / 2e6, "one_way_ms": (am + bm) / 2e6,
            "n_s2m": float(len(a)), "n_m2s": float(len(b))}


def log_offset_ns(master: LogData, slave: LogData) -> float:
    """The master's log clock minus the slave's, ns: what puts the slave's log times on the
    master's. Exact for one boot (their CLOCK_MONOTONIC anchors), else `clock_offset`'s."""
    if same_boot(master, slave):
        return float(master.wall_offset_ns - slave.wall_offset_ns)
    return clock_offset(master, slave)["offset_ms"] * 1e6


def pair_offset(master: LogData, slave: LogData) -> dict[str, Any]:
    """What `teleop log info` says of a pair's clocks: the offset estimated from the link's
    stamps (`clock_offset`), and on one boot the exact one, from the logs' anchors."""
    out: dict[str, Any] = {"master": master.path, "slave": slave.path,
                           "same_boot": same_boot(master, slave),
                           "wall_clock": master.wall_clock and slave.wall_clock}
    out.update(clock_offset(master, slave))
    out["exact_offset_ms"] = ((master.wall_offset_ns - slave.wall_offset_ns) / 1e6
                              if out["same_boot"] else None)
    return out
