"""The state message on the wire: a fixed, versioned, little-endian binary layout.

Layout (version 1, 108 bytes; see ``docs/wire.md``): a 16-byte header (magic, version, role,
session id, status flags), five u64 timing fields, the six float64 values of a `Packet`, and a
CRC32 over everything before it. Flags sit in the header rather than after the values so every
u64 and float64 is 8-byte aligned for readers in other languages.

Timing fields make delay measurable without synchronised clocks: each message echoes the newest
remote sequence number it has received, that message's send time (in the remote's clock) and how
long it was held before this send, so the remote computes a round trip in its own clock as
``now − echo_send_ns − hold_ns``. Send times are ``time.monotonic_ns()``: on one Linux host that
clock is system-wide, so a same-host one-way delay is exact.

`Decoder.decode` never raises on bad bytes: it returns None and counts the reason in
``rejections``. Sequence numbers start at 1 (``echo_seq = 0`` means nothing received yet) and must
increase: a message not newer than the newest accepted is rejected as ``stale``.
"""

from __future__ import annotations

import math
import struct
import zlib
from typing import NamedTuple

from common.packet import Packet

MAGIC = 0x504F4C54              # b"TLOP" read as a little-endian u32
VERSION = 1
ROLE_CODES = {"master": 1, "slave": 2}
_ROLE_NAMES = {v: k for k, v in ROLE_CODES.items()}
U64_MAX = (1 << 64) - 1

_BODY = struct.Struct("<IHHII5Q6d")
_CRC = struct.Struct("<I")
SIZE = _BODY.size + _CRC.size   # 108

REJECTION_KINDS = ("size", "magic", "version", "session", "role", "checksum", "nonfinite",
                   "stale")



class Message(NamedTuple):
    """One decoded state message."""
    role: str           # the sender's role
    session_id: int
    seq: int
    send_ns: int        # sender's time.monotonic_ns() at send
    echo_seq: int       # newest remote seq the sender had received (0: none)
    echo_send_ns: int   # that message's send time, in the receiver's clock
    hold_ns: int        # how long the sender held it before this send
    packet: Packet
    flags: int = 0


def session_id(name: str) -> int:
    """The 32-bit id of a session name on the wire."""
    return zlib.crc32(name.encode("utf-8")) & 0xFFFFFFFF


def encode(msg: Message) -> bytes:
    """The wire bytes of `msg` (raises ValueError/struct.error on out-of-range fields)."""
    p = msg.packet
    body = _BODY.pack(MAGIC, VERSION, ROLE_CODES[msg.role], msg.session_id, msg.flags,
                      msg.seq, msg.send_ns, msg.echo_seq, msg.echo_send_ns, msg.hold_ns,
                      float(p.x1), float(p.x2), float(p.u_f),
                      float(p.a0), float(p.a1), float(p.a2))
    return body + _CRC.pack(zlib.crc32(body))


class Decoder:
    """Checks and decodes the messages of one remote role of one session.

    Keeps the newest accepted sequence number; every rejection is counted by kind.
    """

    def __init__(self, session_name: str, expect_role: str):
        if expect_role not in ROLE_CODES:
            raise ValueError(f"expect_role {expect_role!r} is not one of {', '.join(ROLE_CODES)}")
        self.session_id = session_id(session_name)
        self.expect_role = expect_role
        self._role_code = ROLE_CODES[expect_role]
        self.newest_seq = 0
        self.accepted = 0
        self.rejections: dict[str, int] = dict.fromkeys(REJECTION_KINDS, 0)

    def _reject(self, kind: str) -> None:
        self.rejections[kind] += 1

    def decode(self, data: bytes) -> Message | None:
        """The message in `data`, or None (counted in `rejections`) if it is not acceptable."""
        try:
            raw = bytes(data)
        except (TypeError, ValueError):
            self._reject("size")
            return None
        if len(raw) != SIZE:
            self._reject("size")
            return None
        f = _BODY.unpack_from(raw)
        if f[0] != MAGIC:
            self._reject("magic")
            return None
        if f[1] != VERSION:
            self._reject("version")
            return None
        if _CRC.unpack_from(raw, _BODY.size)[0] != zlib.crc32(memoryview(raw)[:_BODY.size]):
            self._reject("checksum")
            return None
        if f[3] != self.session_id:
            self._reject("session")
            return None
        if f[2] != self._role_code:
            self._reject("role")
            return None
        values = f[10:16]
        if not all(math.isfinite(v) for v in values):
            self._reject("nonfinite")
            return None
        seq = f[5]
        if seq <= self.newest_seq:
            self._reject("stale")
            return None
        self.newest_seq = seq
        self.accepted += 1
        return Message(_ROLE_NAMES[f[2]], f[3], seq, f[6], f[7], f[8], f[9], Packet(*values), f[4])
