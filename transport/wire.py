"""The state message on the wire: a fixed, versioned, little-endian, authenticated binary layout.

Layout (version 2, 136 bytes; see ``docs/wire.md``): a 16-byte header (magic, version, role,
session id, status flags), seven u64 fields (the sender's epoch and sequence number, its send
time, and the echo of the newest remote message it holds), the six float64 values of a
`Packet`, and a 16-byte MAC over everything before it. Every u64 and float64 is 8-byte aligned
for readers in other languages.

Authentication: the MAC is keyed BLAKE2b-128 (``hashlib.blake2b(key=…, digest_size=16)``), the
cheaper of the two standard-library choices per message (`teleop bench link --json` reports
``mac_us``; figures in docs/wire.md). Without a key (``link.allow_unauthenticated``, in-process
links) the same function runs unkeyed: it still detects corruption, like the CRC of version 1,
but proves nothing about the sender. `Decoder.decode` checks the MAC before it gives any other
field a meaning.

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

import hashlib
import hmac
import math
import os
import struct
import time
import zlib
from typing import NamedTuple

import numpy as np

from common.packet import FLAG_HELLO, Packet

MAGIC = 0x504F4C54              # b"TLOP" read as a little-endian u32
VERSION = 2
ROLE_CODES = {"master": 1, "slave": 2}
_ROLE_NAMES = {v: k for k, v in ROLE_CODES.items()}
U64_MAX = (1 << 64) - 1

MAC_SIZE = 16                   # 128-bit tag
MAX_JOINTS = 256                # the joint count is one byte (joints − 1)


def _body(joints: int) -> struct.Struct:
    """The layout before the MAC for `joints` joints: six float64 per joint, field by field."""
    b = _BODIES.get(joints)
    if b is None:
        if not 1 <= joints <= MAX_JOINTS:
            raise ValueError(f"a message carries 1-{MAX_JOINTS} joints, got {joints}")
        b = _BODIES[joints] = struct.Struct(f"<IHBBII7Q{6 * joints}d")
    return b


_BODIES: dict[int, struct.Struct] = {}
_BODY = _body(1)
_HEAD = struct.Struct("<IHBBII7Q")       # the 72 bytes before the values


def size(joints: int = 1) -> int:
    """Bytes of a message of `joints` joints: 88 + 48 per joint."""
    return _body(joints).size + MAC_SIZE


SIZE = size(1)                  # 136: one joint
_PERSON = b"teleop.state.v2"    # BLAKE2b personalisation: a tag for this message and no other
KEY_MIN_BYTES = 16
KEY_MAX_BYTES = 64              # BLAKE2b's longest key

V1_SIZE = 108                   # a version-1 peer's messages are recognised, to say so
_MAGIC_BYTES = struct.pack("<I", MAGIC)

EPOCH_RANDOM_BITS = 22          # low bits of an epoch: random; high bits: wall-clock ms

REJECTION_KINDS = ("size", "mac", "magic", "version", "session", "role", "nonfinite", "epoch",
                   "stale", "speed", "force", "joints")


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
    return hashlib.blake2b(body, key=key or b"", digest_size=MAC_SIZE, person=_PERSON).digest()


class Tagger:
    """`mac` under one key, for every message of a link: the keyed hasher is set up once and
    copied per message (a copy skips the key block's compression that a new keyed BLAKE2b
    does, about half the cost of `mac`). Same tags as `mac`."""

    __slots__ = ("_h",)

    def __init__(self, key: bytes | None):
        self._h = hashlib.blake2b(key=key or b"", digest_size=MAC_SIZE, person=_PERSON)

    def tag(self, body: bytes | memoryview) -> bytes:
        h = self._h.copy()
        h.update(body)
        return h.digest()


def check_key(key: bytes) -> bytes:
    if not KEY_MIN_BYTES <= len(key) <= KEY_MAX_BYTES:
        raise ValueError(f"a link key has {KEY_MIN_BYTES}-{KEY_MAX_BYTES} bytes, got {len(key)}")
    return key


def encode(msg: Message, key: bytes | None = None) -> bytes:
    """The wire bytes of `msg` under `key` (raises ValueError/struct.error on out-of-range fields).
    A packet of arrays over N joints makes a message of N joints (`size(N)`)."""
    p = msg.packet
    if isinstance(p.x1, np.ndarray):
        n = p.x1.size
        _body(n)                        # checks the count
        values = np.empty((6, n), dtype="<f8")
        for i, v in enumerate(p):       # a field one value for all joints is broadcast
            values[i] = v
        body = _HEAD.pack(MAGIC, VERSION, ROLE_CODES[msg.role], n - 1, msg.session_id,
                          msg.flags, msg.epoch, msg.seq, msg.send_ns, msg.echo_epoch,
                          msg.echo_seq, msg.echo_send_ns, msg.hold_ns) + values.tobytes()
        return body + mac(key, body)
    body = _BODY.pack(MAGIC, VERSION, ROLE_CODES[msg.role], 0, msg.session_id, msg.flags,
                      msg.epoch, msg.seq, msg.send_ns, msg.echo_epoch, msg.echo_seq,
                      msg.echo_send_ns, msg.hold_ns,
                      float(p.x1), float(p.x2), float(p.u_f),
                      float(p.a0), float(p.a1), float(p.a2))
    return body + mac(key, body)


class Encoder:
    """`encode` for one sender (role, session, key), the hot path of a link's `publish`: the
    fields go straight into one reused buffer (`struct.Struct.pack_into`), tagged by a
    `Tagger`, with no `Message` built. Same bytes as `encode`."""

    def __init__(self, role: str, session: int, key: bytes | None = None):
        self._role = ROLE_CODES[role]
        self._session = session
        self._key = key
        self._tagger = Tagger(key)
        self._buf = bytearray(SIZE)
        self._body = memoryview(self._buf)[:_BODY.size]
        self._arm: tuple | None = None      # (joints, buffer, body view, values view) of an arm

    def _arm_buffer(self, n: int) -> tuple:
        """An arm's reused buffer, its body and its (6, n) values in place (a session's joint
        count is fixed, so it is made once)."""
        if self._arm is None or self._arm[0] != n:
            nb = _body(n).size                  # checks the count
            buf = bytearray(nb + MAC_SIZE)
            vals = np.ndarray((6, n), dtype="<f8", buffer=buf, offset=_HEAD.size)
            self._arm = (n, buf, memoryview(buf)[:nb], vals)
        return self._arm

    def _encode_arm(self, seq: int, send_ns: int, echo_seq: int, echo_send_ns: int,
                    hold_ns: int, packet: Packet, flags: int, epoch: int, echo_epoch: int
                    ) -> bytes:
        _, buf, body, vals = self._arm_buffer(packet[0].size)
        for i, v in enumerate(packet):      # a field one value for all joints is broadcast
            vals[i] = v
        _HEAD.pack_into(buf, 0, MAGIC, VERSION, self._role, vals.shape[1] - 1, self._session,
                        flags, epoch, seq, send_ns, echo_epoch, echo_seq, echo_send_ns, hold_ns)
        buf[body.nbytes:] = self._tagger.tag(body)
        return bytes(buf)

    def encode(self, seq: int, send_ns: int, echo_seq: int, echo_send_ns: int, hold_ns: int,
               packet: Packet, flags: int, epoch: int, echo_epoch: int) -> bytes:
        """The wire bytes of one message (raises as `encode` does)."""
        x1 = packet[0]
        if not isinstance(x1, float):
            if isinstance(x1, np.ndarray):      # an arm's message
                return self._encode_arm(seq, send_ns, echo_seq, echo_send_ns, hold_ns, packet,
                                        flags, epoch, echo_epoch)
            x1 = float(x1)
        x2, u_f, a0, a1, a2 = packet[1:]
        buf = self._buf
        _BODY.pack_into(buf, 0, MAGIC, VERSION, self._role, 0, self._session, flags, epoch, seq,
                        send_ns, echo_epoch, echo_seq, echo_send_ns, hold_ns, x1, float(x2),
                        float(u_f), float(a0), float(a1), float(a2))
        buf[_BODY.size:] = self._tagger.tag(self._body)
        return bytes(buf)


def plausible(limits: Limits, packet: Packet, prev: tuple[float, int] | None,
              send_ns: int) -> str:
    """"" if `packet` is physically possible after the previous accepted sample `prev`
    = (x1, send_ns) of the same epoch, else the rejection kind ("speed" or "force")."""
    vmax = limits.max_speed
    if isinstance(packet.x1, np.ndarray):       # an arm: every joint's
        if np.abs(packet.x2).max() > vmax:
            return "speed"
        if prev is not None and vmax < math.inf:
            dt = max(send_ns - prev[1], 0) * 1e-9
            if np.abs(packet.x1 - prev[0]).max() > vmax * (dt + limits.slack_s):
                return "speed"
        if np.abs(packet.u_f).max() > limits.max_force:
            return "force"
        return ""
    if abs(packet.x2) > vmax:
        return "speed"
    if prev is not None and vmax < math.inf:
        dt = max(send_ns - prev[1], 0) * 1e-9
        if abs(packet.x1 - prev[0]) > vmax * (dt + limits.slack_s):
            return "speed"
    if abs(packet.u_f) > limits.max_force:
        return "force"
    return ""


class Decoder:
    """Checks and decodes the messages of one remote role of one session.

    Follows the peer's newest epoch and, within it, the newest accepted sequence number;
    every rejection is counted by kind.
    """

    def __init__(self, session_name: str, expect_role: str, key: bytes | None = None,
                 limits: Limits = NO_LIMITS, joints: int = 1):
        if expect_role not in ROLE_CODES:
            raise ValueError(f"expect_role {expect_role!r} is not one of {', '.join(ROLE_CODES)}")
        self.session_id = session_id(session_name)
        self.expect_role = expect_role
        self._role_code = ROLE_CODES[expect_role]
        self._key = None if key is None else check_key(bytes(key))
        self._tagger = Tagger(self._key)
        self.limits = limits
        self.joints = joints
        self._body = _body(joints)
        self._size = self._body.size + MAC_SIZE
        self.peer_joints = 0          # the joint count of a peer's rejected messages (diagnosis)
        self.peer_epoch = 0           # the peer's epoch followed (0: none yet)
        self.newest_seq = 0
        self.restarts = 0             # newer epochs after the first
        self._prev: tuple[float, int] | None = None   # (x1, send_ns) of the newest accepted
        self.accepted = 0
        self.rejections: dict[str, int] = dict.fromkeys(REJECTION_KINDS, 0)
        self.rejected = 0             # every rejection so far, of any kind (never reset)

    def _reject(self, kind: str) -> None:
        self.rejections[kind] += 1
        self.rejected += 1

    def decode(self, data: bytes) -> Message | None:
        """The message in `data`, or None (counted in `rejections`) if it is not acceptable."""
        if type(data) is bytes:
            raw = data
        else:
            try:
                raw = bytes(data)
            except (TypeError, ValueError):
                self._reject("size")
                return None
        if len(raw) != self._size:
            # a version-1 peer, or one with another number of joints, is named as such (a
            # diagnosis only: nothing of it is used)
            if len(raw) == V1_SIZE and raw[:4] == _MAGIC_BYTES:
                self._reject("version")
            elif len(raw) >= 8 and raw[:4] == _MAGIC_BYTES and len(raw) == size(raw[7] + 1):
                self.peer_joints = raw[7] + 1
                self._reject("joints")
            else:
                self._reject("size")
            return None
        nb = self._body.size
        body = memoryview(raw)[:nb]
        if not hmac.compare_digest(self._tagger.tag(body), raw[nb:]):
            self._reject("mac")
            return None
        f = self._body.unpack_from(raw)
        if f[0] != MAGIC:
            self._reject("magic")
            return None
        if f[1] != VERSION:
            self._reject("version")
            return None
        if f[4] != self.session_id:
            self._reject("session")
            return None
        if f[2] != self._role_code:
            self._reject("role")
            return None
        if f[3] != self.joints - 1:       # the same size with other fields: not a real peer
            self._reject("joints")
            return None
        values = f[13:]
        # a sum of finite values is finite unless it overflows; only then is each one looked at
        if not math.isfinite(sum(values)) and not all(math.isfinite(v) for v in values):
            self._reject("nonfinite")
            return None
        epoch, seq, send_ns = f[6], f[7], f[8]
        if epoch == 0 or epoch < self.peer_epoch:
            self._reject("epoch")
            return None
        same = epoch == self.peer_epoch
        if same and seq <= self.newest_seq:
            self._reject("stale")
            return None
        n = self.joints
        packet = Packet(*values) if n == 1 else Packet(
            *np.frombuffer(raw, "<f8", 6 * n, 72).reshape(6, n).copy())
        kind = plausible(self.limits, packet, self._prev if same else None, send_ns)
        if kind:
            self._reject(kind)
            return None
        if not same:
            if self.peer_epoch:
                self.restarts += 1
            self.peer_epoch = epoch
        self.newest_seq = seq
        # a hello's zero values are no position: the first state after it has nothing to be
        # checked against
        self._prev = None if f[5] & FLAG_HELLO else (packet.x1, send_ns)
        self.accepted += 1
        return Message(_ROLE_NAMES[f[2]], f[4], seq, send_ns, f[10], f[11], f[12], packet, f[5],
                       epoch, f[9])
