"""A side's events, logged twice: as `teleop.Event` records and as `foxglove.Log` messages (and
said on stderr as they happen: `common.runtime.console`).

`/<role>/events` holds what the code reads back (kind, detail, experiment time); `/<role>/log`
holds the same events in Foxglove's own Log schema, which its Log panel lists with their level.
"""

from __future__ import annotations

import math
from typing import Any

from common.log.mcaplog import EVENT_FIELDS, McapSink

# Foxglove's LogLevel values (https://docs.foxglove.dev/docs/visualization/message-schemas/log)
UNKNOWN, DEBUG, INFO, WARNING, ERROR, FATAL = range(6)
LEVEL_NAMES = ("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL")

# The level of an event kind; every other kind (start, stop, disabled, a phase reached) is INFO.
# "safe" is the phase entered when the link is lost: the run goes on, with the motor held.
EVENT_LEVELS: dict[str, int] = {"warning": WARNING, "error": ERROR, "safe": WARNING}

# `foxglove.Log` as JSON Schema: the name is what Foxglove recognises, the fields are those of
# its documentation (timestamp, level, message, name, file, line), all required.
FOXGLOVE_LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object", "title": "time", "description": "Timestamp of log message",
            "properties": {"sec": {"type": "integer", "minimum": 0},
                           "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
        },
        "level": {
            "title": "foxglove.LogLevel", "description": "Log level",
            "oneOf": [{"title": name, "const": value} for value, name in enumerate(LEVEL_NAMES)],
        },
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}


def event_text(kind: str, detail: str, t_s: float) -> str:
    """An event in one line, as the Log panel and a side's stderr show it."""
    text = f"{kind}: {detail}" if detail and detail != kind else kind
    if math.isfinite(t_s):
        text += f" (experiment t = {t_s:.3f} s)"
    return text


def log_message(t_ns: int, name: str, kind: str, detail: str, t_s: float) -> dict[str, Any]:
    """One event as a `foxglove.Log` message stamped `t_ns` (the log time of its record: wall
    clock)."""
    text = event_text(kind, detail, t_s)
    return {"timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
            "level": EVENT_LEVELS.get(kind, INFO), "message": text, "name": name,
            "file": "", "line": 0}


class EventLog:
    """The two event channels of one side; `put` writes an event to both."""

    def __init__(self, sink: McapSink, role: str):
        self.sink, self.role = sink, role
        self.event_ch = sink.channel(f"/{role}/events", "teleop.Event", EVENT_FIELDS)
        self.log_ch = sink.schema_channel(f"/{role}/log", FOXGLOVE_LOG_SCHEMA)

    def put(self, t_ns: int, kind: str, detail: str = "", t_s: float = math.nan) -> None:
        """`t_ns` on CLOCK_MONOTONIC (the sink dates it); `t_s` is experiment time, NaN before
        the coupling starts it."""
        self.sink.put(self.event_ch, t_ns, {"t_s": t_s, "kind": kind, "detail": detail})
        self.sink.put(self.log_ch, t_ns, log_message(self.sink.wall_ns(t_ns), self.role, kind,
                                                     detail, t_s))
