"""The wire format (version 2): exact layout, the MAC before anything else, epochs, plausibility,
and a decoder that only ever rejects bad bytes."""

import hashlib
import math
import random
import struct
import zlib

import pytest
from hypothesis import given, settings, strategies as st

from common.packet import Packet
from transport import wire
from transport.wire import Decoder, Limits, Message, encode, new_epoch, session_id

pytestmark = pytest.mark.pure

SID = session_id("pair-1")
KEY = bytes(range(32))
EPOCH = new_epoch(now_ns=1_700_000_000_000_000_000, rand=b"\x01\x02\x03\x04")


def msg(seq=1, role="master", sid=SID, packet=Packet(1.5, -2.25, 0.125, 3.0, 4.0, 5.0), flags=0,
        send_ns=123_456_789, echo_seq=7, echo_send_ns=111, hold_ns=222, epoch=EPOCH, echo_epoch=9):
    return Message(role, sid, seq, send_ns, echo_seq, echo_send_ns, hold_ns, packet, flags, epoch,
                   echo_epoch)


def dec(key=KEY, limits=wire.NO_LIMITS, role="master"):
    return Decoder("pair-1", role, key, limits)


def test_layout_matches_docs():
    data = encode(msg(seq=0x0102030405060708, flags=0xA0B0C0D0), KEY)
    assert len(data) == wire.SIZE == 136
    assert data[:4] == b"TLOP"
    assert struct.unpack_from("<HH", data, 4) == (2, 1)
    assert struct.unpack_from("<I", data, 8)[0] == zlib.crc32(b"pair-1")
    assert struct.unpack_from("<I", data, 12)[0] == 0xA0B0C0D0
    assert struct.unpack_from("<Q", data, 16)[0] == EPOCH
    assert data[24:32] == bytes([8, 7, 6, 5, 4, 3, 2, 1])
    assert struct.unpack_from("<5Q", data, 32) == (123_456_789, 9, 7, 111, 222)
    assert struct.unpack_from("<6d", data, 72) == (1.5, -2.25, 0.125, 3.0, 4.0, 5.0)
    tag = hashlib.blake2b(data[:120], key=KEY, digest_size=16, person=b"teleop.state.v2").digest()
    assert data[120:] == tag


@settings(max_examples=300, deadline=None)
@given(key=st.one_of(st.none(),
                     st.binary(min_size=wire.KEY_MIN_BYTES, max_size=wire.KEY_MAX_BYTES)),
       body=st.binary(max_size=400))
def test_the_mac_is_hashlibs_personalised_blake2b(key, body):
    """The crate's BLAKE2b against the standard library's: keyed, unkeyed, any body length."""
    want = hashlib.blake2b(body, key=key or b"", digest_size=16, person=b"teleop.state.v2")
    assert wire.mac(key, body) == want.digest()
    assert wire.mac(key, bytearray(body)) == want.digest()


def test_a_key_beyond_64_bytes_is_refused_not_a_crash():
    with pytest.raises(ValueError, match="at most 64"):
        wire.mac(bytes(65), b"abc")
    with pytest.raises(ValueError, match="16-64 bytes"):
        Decoder("pair-1", "master", bytes(65))


def test_epochs_grow_with_start_time_and_differ_within_a_millisecond():
    t = 1_750_000_000_123_000_000
    a = new_epoch(now_ns=t, rand=b"\xff\xff\xff\xff")
    b = new_epoch(now_ns=t + 1_000_000, rand=b"\x00\x00\x00\x00")
    assert b > a > 0 and a < 2 ** 64
    assert new_epoch(now_ns=t, rand=b"\x01\x00\x00\x00") != new_epoch(now_ns=t, rand=b"\x02\x00\x00\x00")


def test_round_trip_and_counts():
    d = dec()
    m = msg(seq=5, flags=3)
    assert d.decode(encode(m, KEY)) == m
    assert d.newest_seq == 5 and d.accepted == 1 and d.peer_epoch == EPOCH
    assert sum(d.rejections.values()) == 0


def test_unkeyed_round_trip_and_a_keyed_receiver_rejects_it():
    m = msg()
    assert Decoder("pair-1", "master").decode(encode(m)) == m
    d = dec()
    assert d.decode(encode(m)) is None and d.rejections["mac"] == 1


def test_another_key_is_a_mac_rejection_whatever_the_fields_say():
    d = dec()
    other = bytes(reversed(KEY))
    for m in (msg(), msg(seq=2 ** 62, epoch=2 ** 63), msg(sid=session_id("x")), msg(role="slave")):
        assert d.decode(encode(m, other)) is None
    assert d.rejections["mac"] == 4 and sum(d.rejections.values()) == 4


def resign(data: bytes, key=KEY) -> bytes:
    return data[:120] + wire.mac(key, data[:120])


@pytest.mark.parametrize("kind, data", [
    ("size", encode(msg(), KEY)[:-1]),
    ("size", b""),
    ("version", encode(msg(), KEY)[:4] + bytes(104)),          # a version-1 peer's 108 bytes
    ("mac", encode(msg(), KEY)[:60] + bytes([encode(msg(), KEY)[60] ^ 0x01]) + encode(msg(), KEY)[61:]),
    ("magic", resign(b"XLOP" + encode(msg(), KEY)[4:])),
    ("version", resign(encode(msg(), KEY)[:4] + struct.pack("<H", 1) + encode(msg(), KEY)[6:])),
    ("session", encode(msg(sid=session_id("other")), KEY)),
    ("role", encode(msg(role="slave"), KEY)),
    ("nonfinite", encode(msg(packet=Packet(math.nan, 0.0, 0.0)), KEY)),
    ("nonfinite", encode(msg(packet=Packet(0.0, 0.0, 0.0, 0.0, 0.0, -math.inf)), KEY)),
    ("epoch", encode(msg(epoch=0), KEY)),
])
def test_each_rejection_is_counted(kind, data):
    d = dec()
    assert d.decode(data) is None
    assert d.rejections[kind] == 1
    assert sum(d.rejections.values()) == 1
    assert d.accepted == 0


def test_stale_and_duplicate_sequence_numbers_within_an_epoch():
    d = dec()
    assert d.decode(encode(msg(seq=10), KEY)) is not None
    assert d.decode(encode(msg(seq=10), KEY)) is None
    assert d.decode(encode(msg(seq=9), KEY)) is None
    assert d.decode(encode(msg(seq=0), KEY)) is None
    assert d.rejections["stale"] == 3
    assert d.decode(encode(msg(seq=12), KEY)).seq == 12


def test_a_newer_epoch_is_a_restart_and_an_older_one_a_replay():
    d = dec()
    assert d.decode(encode(msg(seq=5000, epoch=EPOCH), KEY)) is not None
    newer = EPOCH + (1 << wire.EPOCH_RANDOM_BITS)
    got = d.decode(encode(msg(seq=1, epoch=newer), KEY))        # seq starts again: accepted
    assert got is not None and got.epoch == newer and d.restarts == 1 and d.peer_epoch == newer
    assert d.decode(encode(msg(seq=6000, epoch=EPOCH), KEY)) is None     # the old run, replayed
    assert d.rejections["epoch"] == 1
    assert d.decode(encode(msg(seq=1, epoch=newer), KEY)) is None
    assert d.rejections["stale"] == 1
    assert d.decode(encode(msg(seq=2, epoch=newer), KEY)).seq == 2


def test_plausibility_of_speed_and_force():
    lim = Limits(max_speed=100.0, max_force=10.0, slack_s=0.001)
    d = dec(limits=lim)
    assert d.decode(encode(msg(seq=1, send_ns=0, packet=Packet(0.0, 0.0, 0.0)), KEY)) is not None
    # 1 ms later: at most 100 deg/s × (1 + 1) ms = 0.2 deg
    assert d.decode(encode(msg(seq=2, send_ns=10 ** 6, packet=Packet(0.19, 50.0, 9.9)), KEY))
    assert d.decode(encode(msg(seq=3, send_ns=2 * 10 ** 6, packet=Packet(5.0, 0.0, 0.0)), KEY)) is None
    assert d.decode(encode(msg(seq=4, send_ns=3 * 10 ** 6, packet=Packet(0.2, 101.0, 0.0)), KEY)) is None
    assert d.decode(encode(msg(seq=5, send_ns=4 * 10 ** 6, packet=Packet(0.2, 0.0, -10.5)), KEY)) is None
    assert d.rejections["speed"] == 2 and d.rejections["force"] == 1
    # measured from the last accepted sample: a physically possible move is accepted later
    assert d.decode(encode(msg(seq=6, send_ns=60 * 10 ** 6, packet=Packet(5.0, 0.0, 0.0)), KEY))
    # a new epoch has no previous sample: only the absolute bounds apply
    assert d.decode(encode(msg(seq=1, epoch=EPOCH + 1, send_ns=0, packet=Packet(-90.0, 0.0, 0.0)),
                           KEY)) is not None


def test_not_bytes_is_rejected_not_raised():
    d = dec()
    assert d.decode(None) is None
    assert d.decode(12) is None  # bytes(12) would be 12 zero bytes: still the wrong size
    assert d.rejections["size"] == 2


def test_fuzz_100k_random_truncated_flipped_and_forged_messages():
    """Seeded: 100,000 hostile inputs, none raises, none is accepted, every one is counted."""
    rng = random.Random(20261217)
    d = dec(limits=Limits(1000.0, 40.0, 0.001))
    genuine = [encode(msg(seq=k + 1, send_ns=k * 10 ** 6, packet=Packet(k * 1e-3, 1.0, 0.5)), KEY)
               for k in range(64)]
    assert d.decode(genuine[-1]) is not None          # the receiver has a current peer
    forger = bytes(rng.getrandbits(8) for _ in range(32))
    n = 100_000
    for i in range(n):
        g = genuine[rng.randrange(len(genuine))]
        kind = i % 5
        if kind == 0:
            data = rng.randbytes(rng.randrange(0, 2 * wire.SIZE))
        elif kind == 1:
            data = g[:rng.randrange(0, wire.SIZE)]
        elif kind == 2:
            b = bytearray(g)
            for bit in rng.sample(range(8 * wire.SIZE), rng.randrange(1, 4)):   # distinct bits
                b[bit // 8] ^= 1 << (bit % 8)
            data = bytes(b)
        elif kind == 3:                                # well-formed, signed with another key
            data = encode(msg(seq=rng.getrandbits(64), epoch=rng.getrandbits(64),
                              packet=Packet(rng.uniform(-1e3, 1e3), 0.0, 0.0)), forger)
        else:                                          # a replay of the genuine traffic
            data = g
        assert d.decode(data) is None
    assert d.accepted == 1
    assert sum(d.rejections.values()) == n
    assert d.rejections["mac"] >= 0.39 * n and d.rejections["stale"] == n // 5


values = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)
u64 = st.integers(0, wire.U64_MAX)


@settings(max_examples=300, deadline=None)
@given(seq=st.integers(1, wire.U64_MAX), send=u64, eseq=u64, esend=u64, hold=u64,
       vals=st.tuples(values, values, values, values, values, values),
       flags=st.integers(0, 2**32 - 1), role=st.sampled_from(["master", "slave"]),
       epoch=st.integers(1, wire.U64_MAX), eepoch=u64)
def test_round_trip_property(seq, send, eseq, esend, hold, vals, flags, role, epoch, eepoch):
    m = Message(role, SID, seq, send, eseq, esend, hold, Packet(*vals), flags, epoch, eepoch)
    got = Decoder("pair-1", role, KEY).decode(encode(m, KEY))
    assert got == m


@settings(max_examples=500, deadline=None)
@given(seq=st.integers(1, 2**40), vals=st.tuples(values, values, values),
       edits=st.lists(st.tuples(st.integers(0, wire.SIZE - 1), st.integers(0, 255)),
                      min_size=1, max_size=8),
       cut=st.one_of(st.none(), st.integers(0, 2 * wire.SIZE)))
def test_mutated_message_is_rejected(seq, vals, edits, cut):
    good = encode(msg(seq=seq, packet=Packet(*vals)), KEY)
    bad = bytearray(good)
    for pos, byte in edits:
        bad[pos] = byte
    if cut is not None:
        bad = (bad + bytes(wire.SIZE))[:cut]
    d = dec()
    got = d.decode(bytes(bad))
    if bytes(bad) == good:
        assert got is not None
    else:
        assert got is None
        assert sum(d.rejections.values()) == 1
