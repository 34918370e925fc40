"""MCAP logging beside the loop, and reading logs back (also from a writer that was killed).

`McapSink` owns an `mcap.writer.Writer` on its own thread, fed by a bounded queue: the control
loop only does a non-blocking `put`, never waits on disk; when the queue is full a message is
dropped and counted. Chunks are closed (``Writer.flush``) every `flush_interval_s`, so a SIGKILL
loses at most that much and what is still queued (a few tens of messages; GATE_BACKLOG or more
from a gated writer that fell behind), and what is on disk stays readable by a streaming reader
(`read_log`). Messages are JSON with a JSON Schema per channel, which Foxglove can plot.

A field with no value (a NaN: no remote sample yet, no simulated truth on real motors) is left
out of the message rather than written as null: Foxglove's JSON Schema reader takes one type per
field and rejects a channel whose schema says ``["number", "null"]``, while a schema that says
``"number"`` is broken by a null. No field is required, so the message matches its schema, and
`read_log` gives every field the schema names back, a missing one as None.

Log times are wall-clock nanoseconds, so that two machines' logs share Foxglove's time axis and
read as dates: a sink reads CLOCK_REALTIME once, at its open, beside CLOCK_MONOTONIC, and dates
each message put on CLOCK_MONOTONIC (what the loop's pacer and `time.monotonic_ns` read) by the
monotonic time elapsed since, so a step of the wall clock mid-run (NTP) cannot send the log
backwards. The pair it read is the log's ``clock`` metadata (`CLOCK_METADATA`): a reader turns a
log time back into the writer's CLOCK_MONOTONIC with `LogData.monotonic_ns`. Logs written before
have no such record; their log times are CLOCK_MONOTONIC already (offset 0).
"""

from __future__ import annotations

import json
import math
from collections import deque
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import orjson

from common.errors import LogError
from common.runtime.cpu import name_this_thread

PROFILE = "teleop"

EVENT_FIELDS = {"t_s": "number", "kind": "string", "detail": "string"}
CLOCK_METADATA = "clock"      # the wall-clock anchor of a log's times (module docstring)
CLOCK_NOTE = "log_time = realtime_ns + (CLOCK_MONOTONIC - monotonic_ns)"
STATS_FIELDS_NOTE = "free-form numeric statistics"


def json_schema(name: str, props: dict[str, Any]) -> dict[str, Any]:
    """A flat record's JSON Schema: one JSON type per field (or a field's own schema, such as an
    array of an arm's joints), none required (see the module)."""
    return {"title": name, "type": "object",
            "properties": {k: (v if isinstance(v, dict) else {"type": v}) for k, v in props.items()}}


def clock_anchor() -> tuple[int, int]:
    """(CLOCK_MONOTONIC, CLOCK_REALTIME) read together, ns: the wall clock read between two
    monotonic reads, against their midpoint (the pair then errs by at most half a read)."""
    m0 = time.monotonic_ns()
    real = time.clock_gettime_ns(time.CLOCK_REALTIME)
    m1 = time.monotonic_ns()
    return (m0 + m1) // 2, real


def _default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


_FLOATS = (float, np.floating)


_VALUE_BEFORE = frozenset(b":[,")       # what may precede a null that is a value ...
_VALUE_AFTER = frozenset(b",]}")        # ... and follow it


def _cut_nulls(out: bytes) -> bytes | None:
    """orjson's compact bytes of a typed record without the fields the filter of `encode` leaves
    out: a null value, or a flat array of an arm's joints holding one. A typed record holds
    numbers and 1-D arrays of numbers, so a null belongs to the field whose key precedes it; cut
    `,"key":value`, or a leading `"key":value` with the comma after it. None where the bytes are
    not that shape (a "null" inside a key or a string, a nested array): the filter decides."""
    pieces = []
    pos = 0
    n = len(out)
    i = out.find(b"null")
    while i >= 0:
        if out[i - 1] not in _VALUE_BEFORE or i + 4 >= n or out[i + 4] not in _VALUE_AFTER:
            return None
        colon = out.rfind(b'":', 0, i)
        q = out.rfind(b'"', 0, colon) if colon > 0 else -1     # the key's opening quote
        if q < 1:
            return None
        if out[colon + 2] == 0x5B:                  # `[`: an array, flat
            close = out.find(b"]", i)
            if close < 0 or out.find(b"[", colon + 3, close) >= 0:
                return None
            end = close + 1
        elif colon + 2 == i:
            end = i + 4
        else:
            return None
        if q - 1 >= pos and out[q - 1] == 0x2C:     # `,"key":value`
            pieces.append(out[pos:q - 1])
            pos = end
        else:                                  # the first field left: `{"key":value,`
            pieces.append(out[pos:q])
            pos = end + 1 if out[end] == 0x2C else end
        i = out.find(b"null", end)
    pieces.append(out[pos:])
    return b"".join(pieces)


def encode(record: Any) -> bytes:
    # orjson: ~1 µs a tick record against 15-25 µs for json.dumps. A field without a value
    # (None, NaN, inf: orjson writes each as null) is left out (see the module docstring); the
    # filter costs more than the encoding, so it runs only on a record that needs it
    typed = isinstance(record, tuple)    # a typed record (`common.runtime.records`): its fields
    if typed:
        record = record._asdict()        # type: ignore[attr-defined]
    out = orjson.dumps(record, option=orjson.OPT_SERIALIZE_NUMPY, default=_default)
    if b"null" not in out:
        return out
    if typed:
        # a typed record holds numbers (arrays of them for an arm), never free text, so a null
        # field can be cut from the bytes: a slave's record always lacks the operator's x_h, and
        # this takes 1-2 µs where the filter below took ~10 (at eight joints ~100). Anything the
        # cut leaves a null in takes the filter
        lean = _cut_nulls(out)
        if lean is not None and b"null" not in lean:
            return lean
    isfinite = math.isfinite
    return orjson.dumps({k: v for k, v in record.items()
                         if v is not None and not (isinstance(v, _FLOATS) and not isfinite(v))
                         and not (isinstance(v, np.ndarray) and not np.isfinite(v).all())},
                        option=orjson.OPT_SERIALIZE_NUMPY, default=_default)


def _decode(data: bytes) -> Any:
    try:
        return orjson.loads(data)
    except orjson.JSONDecodeError:
        # logs written before orjson could hold NaN/Infinity literals, which json reads
        return json.loads(data)


class McapSink:
    """An MCAP file written from a bounded queue on its own thread."""

    def __init__(self, path: str | Path, metadata: dict[str, dict[str, str]] | None = None,
                 chunk_size: int = 256 * 1024, flush_interval_s: float = 0.5,
                 queue_size: int = 20000, threaded: bool = True):
        from mcap.writer import CompressionType, Writer
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "wb")
        except OSError as err:
            raise LogError(f"cannot write MCAP log {str(self.path)!r}: {err.strerror}") from err
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library="teleop")
        self.monotonic0_ns, self.realtime0_ns = clock_anchor()
        self.wall_offset_ns = self.realtime0_ns - self.monotonic0_ns
        self._w.add_metadata(CLOCK_METADATA, {"realtime_ns": str(self.realtime0_ns),
                                              "monotonic_ns": str(self.monotonic0_ns),
                                              "log_time": CLOCK_NOTE})
        for name, md in (metadata or {}).items():
            self._w.add_metadata(name, {str(k): str(v) for k, v in md.items()})
        self._f.flush()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        # a deque, not a queue.Queue: append/popleft are atomic and take no Python lock, and
        # the writer wakes every DRAIN_PERIOD_S instead of at each put (a Queue's put woke it
        # once a tick: a GIL hand-off and two context switches per tick in the control process)
        self._q: deque = deque()
        self._max = queue_size
        self._stopping = False
        self.dropped = 0
        self.written = 0
        self.flush_interval_s = flush_interval_s
        self._closed = False
        self._clock: Any = None
        self.ungated = 0                    # messages written past a shut gate (backlog)
        self._write_ns = 0.0                # a message's write time, smoothed
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
            self._thread.start()

    def channel(self, topic: str, schema_name: str, props: dict[str, str]) -> int:
        """Register a JSON channel of flat records (idempotent per topic); returns its id."""
        return self.schema_channel(topic, json_schema(schema_name, props))

    def schema_channel(self, topic: str, schema: dict[str, Any]) -> int:
        """Register a JSON channel with a whole JSON Schema, named by its ``title`` (a Foxglove
        schema such as ``foxglove.Log`` is recognised by that name); returns its id."""
        schema_name = schema["title"]
        with self._lock:
            if topic in self._channels:
                return self._channels[topic]
            if schema_name not in self._schemas:
                self._schemas[schema_name] = self._w.register_schema(
                    name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode())
            cid = self._w.register_channel(topic=topic, message_encoding="json",
                                           schema_id=self._schemas[schema_name])
            self._channels[topic] = cid
            return cid

    def put(self, channel_id: int, monotonic_ns: int, record: dict) -> bool:
        """Queue one message stamped `monotonic_ns` (CLOCK_MONOTONIC; logged as wall clock,
        `wall_ns`); never blocks. False (and counted) if the queue is full."""
        if self._thread is None:
            self._write(channel_id, monotonic_ns, record)
            return True
        if len(self._q) >= self._max:
            self.dropped += 1
            return False
        self._q.append((channel_id, monotonic_ns, record))
        return True

    def wall_ns(self, monotonic_ns: int) -> int:
        """The log time of a message stamped `monotonic_ns`: wall-clock ns (the module's)."""
        return monotonic_ns + self.wall_offset_ns

    @property
    def pending(self) -> int:
        """Messages queued and not yet written."""
        return len(self._q)

    def metadata(self, name: str, md: dict[str, Any]) -> None:
        md = {str(k): str(v) for k, v in md.items()}
        if self._thread is not None:
            self._q.append(("meta", name, md))      # never dropped
        else:
            with self._lock:
                self._w.add_metadata(name, md)

    def attachment(self, name: str, media_type: str, data: bytes) -> None:
        now = time.time_ns()
        with self._lock:
            self._w.add_attachment(create_time=now, log_time=now, name=name,
                                   media_type=media_type, data=data)

    def _write(self, cid: int, t: int, record: dict) -> None:
        t0 = time.perf_counter_ns()
        with self._lock:
            t += self.wall_offset_ns
            self._w.add_message(channel_id=cid, log_time=t, publish_time=t, data=encode(record))
        self.written += 1
        # what a message takes to write, smoothed: the gap a writer that is behind needs. A
        # chunk's close (milliseconds, now and then) counts as at most 4 messages, so that it
        # does not shut every gap for a while
        took, est = float(time.perf_counter_ns() - t0), self._write_ns
        if est:
            self._write_ns = est + (min(took, 4.0 * est) - est) * WRITE_SMOOTHING
        else:
            self._write_ns = took

    def gate(self, clock: Any) -> None:
        """Write only between a loop's ticks: `clock` has the loop's coming deadline `next_ns`
        and `period_ns` (a `Pacer`). The writer holds the GIL while it encodes; a loop that
        wakes then waits for it (up to the switch interval) at its deadline. Gated, the writer
        stops `GATE_GUARD` of a period (plus GATE_GUARD_NS) before each deadline and resumes once
        the loop has asked for the next; a loop that stopped ticking no longer gates it.
        A loop whose ticks leave too short a gap for a message (an arm's long ticks on a slow
        host) would hold the writer back for good and the queue would fill and drop. So, once
        `_backlog()` messages wait, the writer may write in any gap a message fits in, up to
        GATE_GUARD_NS before a deadline (never in a tick), looks again just after the tick is
        expected to end (`last_compute_ns` of a `Pacer`) and flushes on time; once `_through()`
        wait, it writes through the shut gate too (counted in `ungated`). The loop may then
        wait for the GIL at a deadline; the log is kept."""
        self._clock = clock

    def _may_write(self, behind: bool = False) -> bool:
        c = self._clock
        if c is None:
            return True
        period = c.period_ns
        left = c.next_ns - time.perf_counter_ns()
        # behind: any gap that a message fits in, with GATE_GUARD_NS to spare
        guard = (GATE_GUARD_NS + self._write_ns if behind
                 else GATE_GUARD * period + GATE_GUARD_NS)
        return left > guard or left < -period

    def _backlog(self) -> int:
        """Messages waiting from which a gated writer is behind: it writes in any gap a message
        fits in (its smoothed write time), up to GATE_GUARD_NS before a deadline. GATE_BACKLOG,
        or a quarter of the queue if that is less."""
        return max(1, min(GATE_BACKLOG, self._max // 4))

    def _through(self) -> int:
        """Messages waiting from which it writes through a shut gate: half the queue."""
        return max(self._backlog() + 1, self._max // 2)

    def _retry_s(self, behind: bool) -> float:
        """How long a writer stopped by the gate sleeps: GATE_RETRY_S; behind, until the tick
        at the coming (or running) deadline is expected to end, if the clock says how long its
        last tick took, else GATE_LATE_S."""
        c = self._clock
        last = getattr(c, "last_compute_ns", None) if behind else None
        if last is None:
            return GATE_RETRY_S
        wait = c.next_ns + last + GATE_MARGIN_NS - time.perf_counter_ns()
        return wait * 1e-9 if wait > GATE_LATE_S * 1e9 else GATE_LATE_S

    def _flush(self) -> None:
        with self._lock:
            self._w.flush()
            self._f.flush()

    def _drain_once(self, gated: bool = False) -> None:
        q = self._q
        while q:
            if gated:
                n = len(q)
                if not self._may_write(n >= self._backlog()):
                    if n < self._through():
                        return
                    self.ungated += 1
            item = q.popleft()
            if item[0] == "meta":
                with self._lock:
                    self._w.add_metadata(item[1], item[2])
            else:
                self._write(*item)

    def _drain(self) -> None:
        name_this_thread("mcap-writer")
        last_flush = time.monotonic()
        while True:
            stopping = self._stopping           # read before emptying: nothing put is left
            self._drain_once(gated=not stopping)
            if stopping:
                break
            now = time.monotonic()
            if self._q:
                # stopped by the gate: resume just after the loop's next deadline. Behind by a
                # backlog it keeps the flushes on time too (what a crash can lose: the queue,
                # and what came since the last flush), in a gap or past half the queue
                n = len(self._q)
                behind = n >= self._backlog() - 1
                if (behind and now - last_flush >= self.flush_interval_s
                        and (self._may_write(True) or n >= self._through() - 1)):
                    self._flush()
                    last_flush = now
                time.sleep(self._retry_s(behind))
                continue
            if now - last_flush >= self.flush_interval_s:
                self._flush()
                last_flush = now
            time.sleep(DRAIN_PERIOD_S)

    def close(self) -> None:
        """Drain what is queued, write the summary, close the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self._stopping = True
            self._thread.join(timeout=30)
            if not self._thread.is_alive():
                self._drain_once()
        with self._lock:
            self._w.finish()
            self._f.close()

    def __enter__(self) -> "McapSink":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


DRAIN_PERIOD_S = 0.02     # the writer thread empties the queue this often
GATE_GUARD = 0.2          # gated: no writing in this part of the period before a deadline ...
GATE_GUARD_NS = 50_000    # ... plus this (about one message's encoding and a GIL hand-off)
# gated: how soon the writer looks again. Each look takes the GIL from a loop that is inside
# its tick (the gate is shut for the whole tick); every 0.3 ms that was two hand-offs in an
# eight-joint tick, and the 20-s eight-joint demo missed 3-44 deadlines a side (mean 19 on the
# master over ten runs); every 0.8 ms, 0-19 (mean 7.6 over eight; docs/arm.md)
GATE_RETRY_S = 0.0008
# gated: this many messages waiting (or a quarter of the queue) and the writer is behind: a
# quarter of a second of tick records at 1 kHz, where a writer that keeps up holds 20-30
GATE_BACKLOG = 250
WRITE_SMOOTHING = 1 / 16  # a message's write time, smoothed over about this many's inverse
GATE_MARGIN_NS = 30_000   # behind: look this long after the tick is expected to have ended ...
GATE_LATE_S = 0.0001      # ... or, in a tick longer than the last, this soon again


@dataclass
class LogData:
    """What a log holds: messages per topic as (log_time_ns, dict), metadata, attachments."""
    path: str
    messages: dict[str, list[tuple[int, dict]]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    complete: bool = True           # False if the file ended early (writer killed)

    def arrays(self, topic: str, joint: int | None = None) -> dict[str, np.ndarray]:
        """One topic as a dict of numpy arrays, one per field (null → nan; a field in whole
        nanoseconds, ``*_ns``, int64). An arm's per-joint fields are (messages × joints) arrays,
        or with `joint` that joint's column."""
        msgs = self.messages.get(topic, [])
        if not msgs:
            return {}
        keys = list(msgs[0][1])
        out = {"log_time_ns": np.array([t for t, _ in msgs], dtype=np.int64)}
        for k in keys:
            vals = [m.get(k) for _, m in msgs]
            if all(isinstance(v, str) for v in vals):
                out[k] = np.array(vals)
                continue
            width = next((len(v) for v in vals if isinstance(v, list)), 0)
            if k.endswith("_ns") and not width and all(type(v) is int for v in vals):
                out[k] = np.array(vals, dtype=np.int64)  # nanoseconds need all 64 bits
            elif width:
                gap = [np.nan] * width
                a = np.array([gap if not isinstance(v, list) else v for v in vals], dtype=float)
                out[k] = a if joint is None else a[:, joint]
            else:
                out[k] = np.array([np.nan if v is None else v for v in vals], dtype=float)
        if "safe" in out and "phase" not in out:      # tick logs before the field's rename
            out["phase"] = out.pop("safe")
        return out

    def topics(self) -> list[str]:
        return sorted(self.messages)

    @property
    def wall_clock(self) -> bool:
        """Whether the log times are wall clock (the ``clock`` record); else CLOCK_MONOTONIC."""
        return CLOCK_METADATA in self.metadata

    @property
    def wall_offset_ns(self) -> int:
        """Log time minus the writer's CLOCK_MONOTONIC: its wall clock at open minus its
        monotonic clock then; 0 for a log from before (monotonic log times)."""
        md = self.metadata.get(CLOCK_METADATA)
        if not md:
            return 0
        try:
            return int(md["realtime_ns"]) - int(md["monotonic_ns"])
        except (KeyError, ValueError) as err:
            raise LogError(f"{self.path!r}: its {CLOCK_METADATA!r} record is malformed: {err}") from err

    def monotonic_ns(self, log_time_ns: Any) -> Any:
        """Log times (an int or an array) as the writer's CLOCK_MONOTONIC: comparable between
        the logs of one boot exactly, whichever clock they were written on."""
        return log_time_ns - self.wall_offset_ns


def read_log(path: str | Path, topics: Iterable[str] | None = None) -> LogData:
    """Read every message of a log with a streaming reader (works on truncated files)."""
    from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    p = Path(path)
    want = set(topics) if topics is not None else None
    data = LogData(path=str(p), complete=False)
    channels: dict[int, str] = {}
    schema_fields: dict[int, tuple[str, ...]] = {}     # schema id -> the fields it names
    fields: dict[int, tuple[str, ...]] = {}            # channel id -> the same
    try:
        f = open(p, "rb")
    except OSError as err:
        raise LogError(f"cannot open MCAP log {str(p)!r}: {err.strerror}") from err
    with f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schema_fields[rec.id] = _schema_fields(rec)
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                    fields[rec.id] = schema_fields.get(rec.schema_id, ())
                elif isinstance(rec, Message):
                    topic = channels.get(rec.channel_id, "?")
                    if want is None or topic in want:
                        msg = _decode(rec.data)
                        names = fields.get(rec.channel_id, ())
                        if len(msg) < len(names):       # fields left out for want of a value
                            msg = {**msg, **{k: None for k in names if k not in msg}}
                        data.messages.setdefault(topic, []).append((rec.log_time, msg))
                elif isinstance(rec, Metadata):
                    data.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Attachment):
                    data.attachments[rec.name] = bytes(rec.data)
                elif isinstance(rec, Footer):
                    data.complete = True
        except Exception as err:  # the truncated tail of a killed writer
            if not data.messages and not channels:
                raise LogError(f"{str(p)!r} is not a readable MCAP log: {err}") from err
    for msgs in data.messages.values():
        msgs.sort(key=lambda m: m[0])
    return data


def _schema_fields(rec: Any) -> tuple[str, ...]:
    """The top-level fields a JSON Schema record names (none for another encoding)."""
    if rec.encoding != "jsonschema":
        return ()
    try:
        return tuple(json.loads(rec.data).get("properties", {}))
    except (ValueError, AttributeError):
        return ()
