"""`teleop bench log`: what one tick record costs the log, hot and at the loop's pace.

The tick records of a side's MCAP log (``/master/tick`` or ``/slave/tick``) are turned back
into the typed records the loop hands the log (`common.runtime.records.TickRecord`: a missing
value NaN, an arm's per-joint fields numpy arrays) and timed through the writer's own path:

- **hot**: each part over all records in a tight loop, best of three: the encoding
  (`common.log.mcaplog.encode`: the typed record to its JSON bytes) and `mcap`'s
  `Writer.add_message` with each chunk compression (zstd, what a side writes; lz4; none), with the
  log's bytes per record for each;
- **paced**: a real `McapSink` (its writer thread, as a side runs it) fed one record every
  `--period-s` from this thread, paced by a loop's own `Pacer`, for `--seconds`; the
  writer thread's CPU over that time (/proc's schedstat, in ns) per record it wrote in it
  (what is still queued when the loop ends is written at once, unpaced, and counted apart).
  Twice: alone, and beside a loop that spends `--tick-us` of Python work each period before
  its put (holding the GIL, walking its own objects through the caches, as a side's tick
  does), the sink gated on its deadlines (`McapSink.gate`) as a side's is. With each, the most
  records that waited in the queue and how many the writer wrote past its shut gate (a tick
  too long for the gap the gate leaves: `mcaplog.GATE_BACKLOG`).

The figures differ by what the writer's thread pays for working in short bursts between sleeps
(a cold cache) and, beside the loop, for sharing the GIL and the caches with it: the hot figure
is the floor of the code, the last one near what a side's ``mcap-writer`` thread costs in
`teleop demo --json`'s ``cpu.threads``.
"""

from __future__ import annotations

import argparse
import io
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from common.cli.helpers import print_json, table
from common.errors import ConfigError, LogError
from common.log import mcaplog
from common.runtime.cpu import thread_cpu_ns, thread_cpu_s
from common.runtime.pacer import Pacer
from common.runtime.records import JOINT_FIELDS, TickRecord, tick_fields

COMPRESSIONS = ("zstd", "lz4", "none")
HOT_REPEATS = 3
TICK_TOPICS = ("/master/tick", "/slave/tick")
DRAIN_WAIT_S = 10.0       # paced part: the most it waits for the writer to empty its queue


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG.mcap", help="a side's MCAP log (e.g. out/demo/slave.mcap "
                   "after `teleop demo`): its tick records are the ones timed")
    p.add_argument("--records", type=int, default=5000,
                   help="tick records taken from the log (default 5000; fewer if it has fewer)")
    p.add_argument("--seconds", type=float, default=3.0,
                   help="paced part: how long to feed the writer thread (default 3)")
    p.add_argument("--period-s", type=float, default=0.001,
                   help="paced part: one record every this many seconds (default 0.001, 1 kHz)")
    p.add_argument("--tick-us", type=float, default=150.0,
                   help="paced part, second run: the Python work a loop does each period before "
                        "its put (default 150 µs, a one-joint tick on this project's VMs)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def tick_records(path: str, limit: int) -> tuple[list[TickRecord], str, int]:
    """Up to `limit` typed tick records of the log at `path`, its tick topic and joints."""
    data = mcaplog.read_log(path)
    topics = [t for t in TICK_TOPICS if t in data.messages]
    if not topics:
        raise LogError(f"{path!r} has no tick records (no {' or '.join(TICK_TOPICS)} topic)")
    topic = topics[0]
    out: list[TickRecord] = []
    joints = None
    for k_msg, (_, msg) in enumerate(data.messages[topic][:limit]):
        try:
            rec, width = _typed(msg)
        except (AttributeError, TypeError, ValueError) as err:
            raise LogError(f"{path!r}: {topic} message {k_msg} is not a tick record: "
                           f"{err}") from err
        if joints is None:
            joints = width
        elif width not in (joints, 0):
            raise LogError(f"{path!r}: {topic} message {k_msg} has {width} joints, the first "
                           f"had {joints}")
        out.append(rec)
    joints = joints or 1
    if joints > 1:      # a joint field the log left out (no value in any joint) is an array too
        nan = np.full(joints, math.nan)
        out = [r._replace(**{k: nan for k in JOINT_FIELDS
                             if not isinstance(getattr(r, k), np.ndarray)}) for r in out]
    return out, topic, joints


def _typed(msg: dict) -> tuple[TickRecord, int]:
    """One decoded tick message as the loop's typed record, and its joints (0: none said)."""
    vals: list[Any] = []
    width = 0
    for k in TickRecord._fields:
        v = msg.get(k)
        if isinstance(v, list):
            if width and len(v) != width:
                raise ValueError(f"field {k!r} has {len(v)} joints, another {width}")
            width = len(v)
            v = np.array([math.nan if x is None else x for x in v], dtype=float)
            if v.ndim != 1:
                raise ValueError(f"field {k!r} is not a flat array")
        elif v is None:
            v = math.nan
        elif not isinstance(v, (int, float)) or isinstance(v, bool):
            raise ValueError(f"field {k!r} is {type(v).__name__}, not a number")
        vals.append(v)
    return TickRecord(*vals), width


def _compression(name: str) -> Any:
    from mcap.writer import CompressionType
    return {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE}[name]


def _best_us(fn: Any, n: int) -> float:
    """The best of `HOT_REPEATS` runs of `fn()` (which handles `n` records), µs a record."""
    best = math.inf
    for _ in range(HOT_REPEATS):
        t0 = time.perf_counter_ns()
        fn()
        best = min(best, (time.perf_counter_ns() - t0) / n / 1e3)
    return best


def hot(records: list[TickRecord]) -> dict[str, Any]:
    """The encoding and each compression's add_message, µs a record, and bytes a record."""
    from mcap.writer import Writer
    n = len(records)
    encode = mcaplog.encode
    out: dict[str, Any] = {"encode_us": _best_us(lambda: [encode(r) for r in records], n)}
    blobs = [encode(r) for r in records]
    out["json_bytes"] = sum(map(len, blobs)) / n
    for name in COMPRESSIONS:
        sizes = []

        def write() -> None:
            buf = io.BytesIO()
            w = Writer(buf, chunk_size=256 * 1024, compression=_compression(name))
            w.start(profile=mcaplog.PROFILE, library="teleop bench log")
            cid = w.register_channel(topic="/bench/tick", message_encoding="json",
                                     schema_id=w.register_schema(name="teleop.Tick",
                                                                 encoding="jsonschema",
                                                                 data=b"{}"))
            for i, b in enumerate(blobs):
                w.add_message(channel_id=cid, log_time=i, publish_time=i, data=b)
            w.finish()
            sizes.append(len(buf.getvalue()))

        out[f"add_message_us_{name}"] = _best_us(write, n)
        out[f"file_bytes_{name}"] = sizes[-1] / n
    return out


def _work(until_ns: int, objs: list[dict[str, float]]) -> None:
    """Python work until `until_ns`: a walk over `objs` (a loop's state, through the caches)."""
    pc = time.perf_counter_ns
    while pc() < until_ns:
        for o in objs:
            o["x"] = o["x"] * 0.5 + o["v"]


def _writer_tid() -> int | None:
    """The thread id of this process's (newest) log writer thread."""
    tids = [t for t, (name, _) in thread_cpu_s().items() if name == "mcap-writer"]
    return max(tids) if tids else None


def paced(records: list[TickRecord], joints: int, seconds: float, period_s: float,
          tick_us: float = 0.0) -> dict[str, Any]:
    """A real McapSink fed one record each `period_s` for `seconds`, after `tick_us` of Python
    work each period: its writer thread's CPU over that time (schedstat, ns) per record it
    wrote in it. The loop stops at `seconds` even if its ticks overran."""
    objs = [{"x": float(i), "v": 1.0} for i in range(64)]
    with tempfile.TemporaryDirectory(prefix="teleop-bench-log-") as d:
        sink = mcaplog.McapSink(Path(d) / "bench.mcap")
        try:
            cid = sink.channel("/bench/tick", "teleop.Tick" if joints == 1 else
                               f"teleop.Tick{joints}", tick_fields(joints))
            time.sleep(0.05)                    # the writer thread named and waiting
            tid = _writer_tid()
            cpu0 = thread_cpu_ns(tid) if tid is not None else None
            written0 = sink.written
            n = max(1, round(seconds / period_s))
            work_ns = int(tick_us * 1e3)
            backlog = put = 0
            pacer = Pacer(period_s)             # the loop's own: deadlines, its ticks' length
            if work_ns:
                sink.gate(pacer)                # stops at the deadlines, as a side's does
            t0 = pacer.start()
            end = t0 + n * pacer.period_ns
            while put < n:
                if pacer.wait() >= end:
                    break
                if work_ns:
                    _work(time.perf_counter_ns() + work_ns, objs)
                sink.put(cid, put, records[put % len(records)])
                put += 1
                backlog = max(backlog, sink.pending)
            # the figures of the paced time only: what is written after the loop, at once,
            # is not paced
            t1 = time.perf_counter_ns()
            cpu1 = thread_cpu_ns(tid) if tid is not None else None
            written = sink.written - written0
            drained = time.perf_counter() + DRAIN_WAIT_S      # everything put, written
            while sink.written - written0 + sink.dropped < put and time.perf_counter() < drained:
                time.sleep(mcaplog.DRAIN_PERIOD_S)
            total = sink.written - written0
        finally:
            sink.close()
    wall = (t1 - t0) * 1e-9
    cpu = (cpu1 - cpu0) * 1e-9 if cpu0 is not None and cpu1 is not None else math.nan
    return {"seconds": wall, "put": put, "written_while_paced": written, "written": total,
            "dropped": sink.dropped, "tick_us": tick_us, "max_pending": backlog,
            "ungated": sink.ungated, "writer_cpu": cpu / wall,
            "writer_us_per_record": cpu / written * 1e6 if written else math.nan}


def run(args: argparse.Namespace) -> int:
    period_us = args.period_s * 1e6
    for name, v, ok in (("--records", args.records, args.records >= 1),
                        ("--seconds", args.seconds, 0 < args.seconds <= 600),
                        ("--period-s", args.period_s, 1e-5 <= args.period_s <= 1.0),
                        ("--tick-us", args.tick_us, 0 <= args.tick_us < period_us)):
        if not ok:
            raise ConfigError(f"{name} {v!r}: out of range (--records ≥ 1, "
                              f"0 < --seconds ≤ 600, 1e-5 ≤ --period-s ≤ 1, "
                              f"0 ≤ --tick-us < the period)")
    records, topic, joints = tick_records(args.log, args.records)
    if not records:
        raise LogError(f"{args.log!r}: {topic} holds no records")
    h = hot(records)
    alone = paced(records, joints, args.seconds, args.period_s)
    beside = paced(records, joints, args.seconds, args.period_s, args.tick_us)
    out = {"log": args.log, "topic": topic, "joints": joints, "records": len(records),
           "period_s": args.period_s, "hot": h, "paced": alone, "beside_loop": beside}
    if args.json:
        print_json(out)
        return 0
    print(f"log record cost: {len(records)} records of {topic} in {args.log} ({joints} joint(s), "
          f"{h['json_bytes']:.0f} B of JSON each)")
    rows = [["encode (typed record → JSON)", f"{h['encode_us']:.1f}", ""]]
    for name in COMPRESSIONS:
        rows.append([f"add_message, {name} chunks", f"{h[f'add_message_us_{name}']:.1f}",
                     f"{h[f'file_bytes_{name}']:.0f}"])
    every = f"1 every {args.period_s * 1e3:g} ms"
    rows.append([f"writer thread, paced ({every})", f"{alone['writer_us_per_record']:.1f}", ""])
    rows.append([f"writer thread, {every} beside {args.tick_us:g} µs of loop work",
                 f"{beside['writer_us_per_record']:.1f}", ""])
    print(table(rows, ["part (hot: best of 3; paced: zstd)", "µs / record", "log B / record"]))
    for label, p in (("paced", alone), ("beside the loop", beside)):
        print(f"{label}: {p['put']} records put in {p['seconds']:.1f} s, "
              f"{p['written_while_paced']} written meanwhile, writer thread "
              f"{p['writer_cpu']:.3f} of a core; at most {p['max_pending']} waiting, "
              f"{p['ungated']} written past the shut gate, {p['dropped']} dropped")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="teleop bench log", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))
