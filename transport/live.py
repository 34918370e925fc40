"""The live Foxglove view of a side: its tick, log and statistics channels on a WebSocket.

`LiveView` is a stream of `common.runtime.stream` (it runs on the tap's thread, never the
loop's): the tick channel every `every`-th tick (`live.rate_hz`), the events as `foxglove.Log`,
the link and loop statistics each second, under the topics and schemas of the side's MCAP log
(docs/foxglove.md), each message the log's own bytes (`common.log.mcaplog`'s encoder).

It hands them to an output: `FoxgloveServer`, a server of the `foxglove-sdk` package in this
process (`teleop master/slave --live [HOST:]PORT`), or `Forward`, datagrams to the one server of
`teleop demo --live PORT`, which `ForwardReceiver` serves with both sides' channels. A datagram
is a header (log time, topic and schema lengths), the topic, the schema (sent with a topic's
first message and again each second, so a receiver that started late learns it), the message.
"""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from typing import Any

import orjson

from common.config import Config
from common.errors import ConfigError
from common.log.events import FOXGLOVE_LOG_SCHEMA, log_message
from common.log.mcaplog import encode as encode_record   # the log's bytes: the fields match
from common.log.mcaplog import json_schema
from common.runtime.records import tick_fields
from common.runtime.shell import tick_schema_name
from common.runtime.stream import decimation

HEADER = struct.Struct("<QHI")     # log time (ns), topic length, schema length
SCHEMA_EVERY_NS = 1_000_000_000    # a forwarded topic's schema goes along again after this
MAX_DATAGRAM = 65507               # UDP over IPv4: a bigger message is dropped and counted
CLOSE_GRACE_S = 0.3                # a server's last messages (the run's stop, disable) go out


def tick_schema(joints: int) -> dict[str, Any]:
    """The tick channel's JSON Schema as the side's log registers it (`SideLog`)."""
    return json_schema(tick_schema_name(joints), tick_fields(joints))


class FoxgloveServer:
    """A Foxglove WebSocket server of its own context: a channel per topic, made at its first
    message. Its clients' queues are the SDK's (`message_backlog_size`, oldest dropped)."""

    def __init__(self, host: str, port: int, name: str):
        import foxglove
        self._fg = foxglove
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port,
                                                context=self.context)
        except Exception as err:  # noqa: BLE001 - the SDK's bind errors have no own type
            raise ConfigError(f"--live {host}:{port}: cannot serve the Foxglove view: {err}; "
                              f"choose another port") from err
        self.host, self.port = host, self.server.port
        self.channels: dict[str, Any] = {}
        self.sent = 0

    def declare(self, topic: str, schema: dict[str, Any]) -> Any:
        """The topic's channel, advertised to clients from now on (made once)."""
        ch = self.channels.get(topic)
        if ch is None:
            ch = self._fg.Channel(topic, message_encoding="json", context=self.context,
                                  schema=self._fg.Schema(name=schema["title"], encoding="jsonschema",
                                                         data=json.dumps(schema).encode()))
            self.channels[topic] = ch
        return ch

    def put(self, topic: str, schema: dict[str, Any] | None, t_ns: int, payload: bytes) -> bool:
        ch = self.channels.get(topic)
        if ch is None:
            if schema is None:
                return False
            ch = self.declare(topic, schema)
        ch.log(payload, log_time=t_ns)
        self.sent += 1
        return True

    def summary(self) -> dict[str, Any]:
        return {"url": f"ws://{self.host}:{self.port}", "messages": self.sent}

    def close(self) -> None:
        if self.sent:
            time.sleep(CLOSE_GRACE_S)    # the exit path, the actuator long disabled
        self.server.stop()


class Forward:
    """Datagrams to a `ForwardReceiver` (non-blocking: one that cannot go is dropped, counted)."""

    def __init__(self, host: str, port: int):
        self.addr = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self._schema_ns: dict[str, int] = {}
        self.sent = self.dropped = 0

    def put(self, topic: str, schema: dict[str, Any] | None, t_ns: int, payload: bytes) -> bool:
        now = time.monotonic_ns()
        last = self._schema_ns.get(topic)
        sch = b""
        if schema is not None and (last is None or now - last >= SCHEMA_EVERY_NS):
            sch = orjson.dumps(schema)
        tb = topic.encode()
        data = HEADER.pack(t_ns, len(tb), len(sch)) + tb + sch + payload
        try:
            if len(data) > MAX_DATAGRAM:
                raise OSError("datagram too long")
            self.sock.sendto(data, self.addr)
        except OSError:
            self.dropped += 1
            return False
        if sch:
            self._schema_ns[topic] = now
        self.sent += 1
        return True

    def declare(self, topic: str, schema: dict[str, Any]) -> None:
        """The topic and its schema without a message (an empty payload): the receiver's server
        advertises the channel before its first message."""
        tb, sch = topic.encode(), orjson.dumps(schema)
        try:
            self.sock.sendto(HEADER.pack(0, len(tb), len(sch)) + tb + sch, self.addr)
        except OSError:
            self.dropped += 1

    def summary(self) -> dict[str, Any]:
        return {"forward": f"{self.addr[0]}:{self.addr[1]}", "sent": self.sent,
                "dropped": self.dropped}

    def close(self) -> None:
        self.sock.close()


class ForwardReceiver:
    """`Forward`'s datagrams from any number of sides, served by one `FoxgloveServer`."""

    def __init__(self, server: FoxgloveServer, host: str = "127.0.0.1"):
        self.server = server
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind((host, 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.received = self.unknown = self.malformed = 0
        self._schemas: dict[str, dict] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-forward", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(MAX_DATAGRAM)
            except socket.timeout:
                continue
            except OSError:
                return
            self.take(data)

    def take(self, data: bytes) -> None:
        try:
            t_ns, nt, ns = HEADER.unpack_from(data)
            at = HEADER.size
            topic = data[at:at + nt].decode()
            if ns:
                self._schemas.setdefault(topic, orjson.loads(data[at + nt:at + nt + ns]))
            payload = data[at + nt + ns:]
        except (struct.error, UnicodeDecodeError, orjson.JSONDecodeError):
            self.malformed += 1
            return
        if not payload:             # a side declares its channel (`Forward.declare`)
            if topic in self._schemas:
                self.server.declare(topic, self._schemas[topic])
            return
        if self.server.put(topic, self._schemas.get(topic), t_ns, payload):
            self.received += 1
        else:
            self.unknown += 1       # a topic whose schema has not come yet

    def summary(self) -> dict[str, Any]:
        return {**self.server.summary(), "received": self.received,
                "before_schema": self.unknown, "malformed": self.malformed}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()
        self.server.close()


class LiveView:
    """A side's channels, streamed (a `common.runtime.stream` stream)."""

    name = "live"

    def __init__(self, cfg: Config, role: str, out: FoxgloveServer | Forward):
        self.every = decimation(cfg.live.rate_hz, cfg.runtime.period_s)
        self.role, self.out = role, out
        self.tick_topic, self.log_topic = f"/{role}/tick", f"/{role}/log"
        self.tick_schema = tick_schema(cfg.joints)
        self._stats_schemas: dict[str, dict] = {}
        # advertised before the loop starts: a client then subscribes while the side waits for
        # its peer, not after the first tick (a short run on a loaded host could end first)
        out.declare(self.tick_topic, self.tick_schema)
        out.declare(self.log_topic, FOXGLOVE_LOG_SCHEMA)

    def tick(self, t_ns: int, rec: Any) -> None:
        self.out.put(self.tick_topic, self.tick_schema, t_ns, encode_record(rec))

    def event(self, t_ns: int, kind: str, detail: str, t_s: float) -> None:
        self.out.put(self.log_topic, FOXGLOVE_LOG_SCHEMA, t_ns,
                     orjson.dumps(log_message(t_ns, self.role, kind, detail, t_s)))

    def stats(self, topic: str, schema: str, t_ns: int, rec: dict) -> None:
        sch = self._stats_schemas.get(topic)
        if sch is None:     # as the log's `StatsChannel`: the keys of the first message
            sch = self._stats_schemas[topic] = json_schema(schema, {k: "number" for k in rec})
        self.out.put(topic, sch, t_ns, encode_record(rec))

    def summary(self) -> dict[str, Any]:
        return {"every": self.every, **self.out.summary()}

    def close(self) -> None:
        self.out.close()


def serve_pair(host: str, port: int) -> ForwardReceiver:
    """`teleop demo --live`: one server for both sides, fed by their `--live-forward`."""
    return ForwardReceiver(FoxgloveServer(host, port, "teleop demo"))
