"""A Foxglove WebSocket client for the live-view tests, written from the protocol's description
(foxglove/ws-protocol, docs/spec.md; the SDK's server names it `foxglove.sdk.v1`, the same
protocol as `foxglove.websocket.v1`): JSON text frames `serverInfo`/`advertise`, a `subscribe`
from the client, binary frames opcode 0x01 = subscription id (u32 LE), log time (u64 LE), the
message bytes."""

from __future__ import annotations

import asyncio
import json
import re
import socket
import struct
import threading
import time
from dataclasses import dataclass, field

import websockets

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01
UNKNOWN = re.compile(r"Unknown channel ID: (\d+)")   # the SDK's status text (connected_client.rs)
MAX_RESUBSCRIBE = 5


@dataclass
class Received:
    channels: dict[int, dict] = field(default_factory=dict)     # channel id -> its advertisement
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)  # topic -> (t, data)
    server_info: dict = field(default_factory=dict)
    resubscribed: int = 0          # subscriptions the server refused at once and took again

    def topics(self) -> set[str]:
        return {c["topic"] for c in self.channels.values()}


async def _connect(port: int, deadline: float, rcvbuf: int = 0):
    while True:
        try:
            sock = None
            if rcvbuf:
                sock = socket.socket()
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
                sock.connect(("127.0.0.1", port))
                return await websockets.connect(f"ws://127.0.0.1:{port}", sock=sock,
                                                subprotocols=[SUBPROTOCOL], max_size=None,
                                                max_queue=1)
            return await websockets.connect(f"ws://127.0.0.1:{port}",
                                            subprotocols=[SUBPROTOCOL], max_size=None)
        except OSError:
            if sock is not None:
                sock.close()
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)


async def _read(port: int, want: set[str], connect_s: float, bound_s: float,
                stalled: threading.Event | None) -> Received:
    """Connect (retrying until `connect_s`), subscribe to each advertised topic in `want` and
    read until the server closes or `bound_s` passes (a test's bound, not a measurement). A
    `stalled` client subscribes with a tiny receive buffer and then reads nothing more until
    the event is set."""
    got = Received()
    ws = await _connect(port, time.monotonic() + connect_s,
                        rcvbuf=4096 if stalled is not None else 0)
    end = time.monotonic() + bound_s
    subs: dict[int, str] = {}
    sub_channel: dict[int, int] = {}        # subscription id -> channel id
    retries: dict[int, int] = {}            # channel id -> subscriptions sent again
    try:
        while time.monotonic() < end:
            try:
                m = await asyncio.wait_for(ws.recv(), max(0.1, end - time.monotonic()))
            except (asyncio.TimeoutError, websockets.ConnectionClosed):
                break
            if isinstance(m, str):
                d = json.loads(m)
                if d.get("op") == "serverInfo":
                    got.server_info = d
                elif d.get("op") == "status" and (
                        u := UNKNOWN.fullmatch(d.get("message", ""))) is not None:
                    # the SDK advertises a channel before it records it for the client (its
                    # `advertise_channels` sends, then registers): a subscription that comes
                    # back at once can find it unknown; it is known a moment later
                    cid = int(u.group(1))
                    again = [{"id": sid, "channelId": cid} for sid, c in sub_channel.items()
                             if c == cid]
                    if again and retries.get(cid, 0) < MAX_RESUBSCRIBE:
                        retries[cid] = retries.get(cid, 0) + 1
                        got.resubscribed += 1
                        await asyncio.sleep(0.01)
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": again}))
                elif d.get("op") == "advertise":
                    new = []
                    for c in d["channels"]:
                        got.channels[c["id"]] = c
                        if c["topic"] in want:
                            sid = len(subs) + 1
                            subs[sid] = c["topic"]
                            sub_channel[sid] = c["id"]
                            new.append({"id": sid, "channelId": c["id"]})
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                        if stalled is not None and len(subs) == len(want):
                            while not stalled.is_set() and time.monotonic() < end:
                                await asyncio.sleep(0.1)
                            break
            elif m[0] == MESSAGE_DATA:
                sid, t_ns = struct.unpack_from("<IQ", m, 1)
                got.messages.setdefault(subs[sid], []).append((t_ns, bytes(m[13:])))
    finally:
        await ws.close()
    return got


def read_live(port: int, want: set[str], connect_s: float = 60.0, bound_s: float = 60.0,
              stalled: threading.Event | None = None) -> Received:
    return asyncio.run(_read(port, want, connect_s, bound_s, stalled))
