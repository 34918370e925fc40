"""The state message on the wire: a fixed, versioned, little-endian, authenticated binary layout.

Layout (version 2, 136 bytes; see ``docs/wire.md``): a 16-byte header (magic, version, role,
session id, status flags), seven u64 fields (the sender's epoch and sequence number, its send
time, and the echo of the newest remote message it holds), the six float64 values of a
`Packet`, and a 16-byte MAC over everything before it. Every u64 and float64 is 8-byte aligned
for readers in other languages.

The encoding, the MAC and every check of the decoder are the control core's
(`common/core/src/wire.rs`, through `common._core`): this module names the fields, draws epochs
and turns the crate's results into `Message` and `Packet`.

Authentication: the MAC is keyed BLAKE2b-128, personalised (the same tag as
``hashlib.blake2b(body, key=…, digest_size=16, person=…)``), the cheaper of the two standard
choices per message (`teleop bench link --json` reports ``mac_us``; figures in docs/wire.md).
Without a key (``link.allow_unauthenticated``, in-process links) the same function runs
unkeyed: it still detects corruption, like the CRC of version 1, but proves nothing about the
sender. `Decoder.decode` checks the MAC before it gives any other field a meaning.

Epochs: every process draws a fresh 64-bit epoch at start (`new_epoch`: milliseconds of wall
clock in the high bits, random low bits), so a later start has a larger epoch. ``seq`` orders
the messages of one epoch. The decoder follows the newest authenticated epoch of its peer: a
newer one is a peer restart (counted in ``restarts``; sequence and plausibility state start
again), an older one is a replay of an earlier run and is rejected. ``echo_epoch`` says which
epoch of the receiver the sender has accepted, so each side can tell when the other has heard
*this* process (`transport.link` couples only then).

Timing fields make delay measurable without synchronised clocks: each message echoes the newest
remote sequence number it has received, that message's send time (in the remote's clock) and how
long it was held before this send, so the remote computes a round trip in its own clock as
``now − echo_send_ns − hold_ns``. Send times are ``time.monotonic_ns()``: on one Linux host that
clock is system-wide, so a same-host one-way delay is exact.

Plausibility (`Limits`): an authenticated message whose velocity or position change since the
previous accepted one implies a speed beyond ``max_speed``, or whose force estimate is beyond
``max_force``, is rejected; what an accepted peer sends is still checked against physics.

`Decoder.decode` never raises on bad bytes: it returns None and counts the reason in
``rejections``.
"""

from __future__ import annotations

import math
import os
import time
import zlib
from typing import NamedTuple

from common import _core
from common.packet import FLAG_HELLO, Packet

MAGIC = _core.WIRE_MAGIC                # b"TLOP" read as a little-endian u32
VERSION = _core.WIRE_VERSION
ROLE_CODES = {"master": 1, "slave": 2}
U64_MAX = (1 << 64) - 1

MAC_SIZE = _core.WIRE_MAC_SIZE          # 128-bit tag
MAX_JOINTS = _core.WIRE_MAX_JOINTS      # the joint count is one byte (joints − 1)


def size(joints: int = 1) -> int:
    """Bytes of a message of `joints` joints: 88 + 48 per joint (ValueError beyond 1-256)."""
    return _core.wire_size(joints)


SIZE = size(1)                          # 136: one joint
KEY_MIN_BYTES = 16
KEY_MAX_BYTES = _core.WIRE_KEY_MAX_BYTES   # BLAKE2b's longest key

V1_SIZE = _core.WIRE_V1_SIZE            # a version-1 peer's messages are recognised, to say so

EPOCH_RANDOM_BITS = 22          # low bits of an epoch: random; high bits: wall-clock ms

REJECTION_KINDS = _core.WIRE_REJECTION_KINDS   # the keys of `Decoder.rejections`, check order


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
    epoch: int = 0      # the sender's process epoch
    echo_epoch: int = 0  # the receiver's epoch the sender has accepted (0: none yet)


class Limits(NamedTuple):
    """What a remote state may physically be (inf: not checked)."""
    max_speed: float = math.inf     # deg/s, reported or implied by successive positions
    max_force: float = math.inf     # |u_f|, force units
    slack_s: float = 0.0            # timing uncertainty between a sample's reading and its send


NO_LIMITS = Limits()


def session_id(name: str) -> int:
    """The 32-bit id of a session name on the wire."""
    return zlib.crc32(name.encode("utf-8")) & 0xFFFFFFFF


def new_epoch(now_ns: int | None = None, rand: bytes | None = None) -> int:
    """A fresh process epoch: wall-clock milliseconds above `EPOCH_RANDOM_BITS` random bits, so
    a process started later draws a larger one (and two started in the same millisecond differ).
    Never 0, which means "none" in ``echo_epoch``."""
    global _last_epoch
    ms = (time.time_ns() if now_ns is None else now_ns) // 1_000_000
    r = int.from_bytes(os.urandom(4) if rand is None else rand, "little")
    low = r & ((1 << EPOCH_RANDOM_BITS) - 1)
    epoch = (((ms << EPOCH_RANDOM_BITS) | low) & U64_MAX) or 1
    if now_ns is None:
        # links opened later in this process (a restart in place, tests) draw larger ones too,
        # even within one millisecond
        epoch = _last_epoch = max(epoch, _last_epoch + 1)
    return epoch


_last_epoch = 0


def mac(key: bytes | None, body: bytes | memoryview) -> bytes:
    """The 16-byte tag of `body` under `key` (None: unkeyed, an integrity check only)."""
    return _core.wire_mac(key, body)


def check_key(key: bytes) -> bytes:
    if not KEY_MIN_BYTES <= len(key) <= KEY_MAX_BYTES:
        raise ValueError(f"a link key has {KEY_MIN_BYTES}-{KEY_MAX_BYTES} bytes, got {len(key)}")
    return key


class Encoder(_core.WireEncoder):
    """The messages of one sender (role, session, key), the hot path of a link's `publish`:
    `encode(seq, send_ns, echo_seq, echo_send_ns, hold_ns, packet, flags, epoch, echo_epoch)`
    is one call into the crate, the keyed MAC set up once. A packet of arrays over N joints
    makes a message of N joints (`size(N)`); a field of one value is every joint's. Raises
    TypeError, ValueError or OverflowError on a field it cannot encode."""

    def __new__(cls, role: str, session: int, key: bytes | None = None) -> "Encoder":
        return super().__new__(cls, ROLE_CODES[role], session, key)


def encode(msg: Message, key: bytes | None = None) -> bytes:
    """The wire bytes of `msg` under `key` (raises as `Encoder.encode` does)."""
    return Encoder(msg.role, msg.session_id, key).encode(
        msg.seq, msg.send_ns, msg.echo_seq, msg.echo_send_ns, msg.hold_ns, msg.packet, msg.flags,
        msg.epoch, msg.echo_epoch)


def plausible(limits: Limits, packet: Packet, prev: tuple[float, int] | None,
              send_ns: int) -> str:
    """"" if `packet` is physically possible after the previous accepted sample `prev`
    = (x1, send_ns) of the same epoch, else the rejection kind ("speed" or "force"): the
    decoder's own check."""
    return _core.wire_plausible(*limits, packet.x1, packet.x2, packet.u_f, prev, send_ns)


class Decoder(_core.WireDecoder):
    """Checks and decodes the messages of one remote role of one session.

    Follows the peer's newest epoch and, within it, the newest accepted sequence number;
    every rejection is counted by kind (`rejections`, a dict; `rejected`, the total). Also
    read: `accepted`, `peer_epoch`, `newest_seq`, `restarts`, `peer_joints`, `session_id`,
    `joints`.
    """

    def __new__(cls, session_name: str, expect_role: str, key: bytes | None = None,
                limits: Limits = NO_LIMITS, joints: int = 1) -> "Decoder":
        if expect_role not in ROLE_CODES:
            raise ValueError(f"expect_role {expect_role!r} is not one of {', '.join(ROLE_CODES)}")
        key = None if key is None else check_key(bytes(key))
        return super().__new__(cls, session_id(session_name), ROLE_CODES[expect_role],
                               expect_role, key, tuple(limits), joints, FLAG_HELLO, Packet,
                               Message)

    def __init__(self, session_name: str, expect_role: str, key: bytes | None = None,
                 limits: Limits = NO_LIMITS, joints: int = 1):
        self.expect_role = expect_role
        self.limits = limits
