"""The wire format: exact layout, round trips, and a decoder that only ever rejects bad bytes."""

import math
import struct
import zlib

import pytest
from hypothesis import given, settings, strategies as st

from common.packet import Packet
from transport import wire
from transport.wire import Decoder, Message, encode, session_id

SID = session_id("pair-1")


def msg(seq=1, role="master", sid=SID, packet=Packet(1.5, -2.25, 0.125, 3.0, 4.0, 5.0), flags=0,
        send_ns=123_456_789, echo_seq=7, echo_send_ns=111, hold_ns=222):
    return Message(role, sid, seq, send_ns, echo_seq, echo_send_ns, hold_ns, packet, flags)


def test_layout_matches_docs():
    data = encode(msg(seq=0x0102030405060708, flags=0xA0B0C0D0))
    assert len(data) == wire.SIZE == 108
    assert data[:4] == b"TLOP"
    assert struct.unpack_from("<HH", data, 4) == (1, 1)
    assert struct.unpack_from("<I", data, 8)[0] == zlib.crc32(b"pair-1")
    assert struct.unpack_from("<I", data, 12)[0] == 0xA0B0C0D0
    assert data[16:24] == bytes([8, 7, 6, 5, 4, 3, 2, 1])
    assert struct.unpack_from("<5Q", data, 16)[1:] == (123_456_789, 7, 111, 222)
    assert struct.unpack_from("<6d", data, 56) == (1.5, -2.25, 0.125, 3.0, 4.0, 5.0)
    assert struct.unpack_from("<I", data, 104)[0] == zlib.crc32(data[:104])


def test_round_trip_and_counts():
    d = Decoder("pair-1", "master")
    m = msg(seq=5, flags=3)
    assert d.decode(encode(m)) == m
    assert d.newest_seq == 5 and d.accepted == 1
    assert sum(d.rejections.values()) == 0


@pytest.mark.parametrize("kind, data", [
    ("size", encode(msg())[:-1]),
    ("size", b""),
    ("magic", b"XLOP" + encode(msg())[4:]),
    ("checksum", encode(msg())[:60] + bytes([encode(msg())[60] ^ 0x01]) + encode(msg())[61:]),
    ("session", encode(msg(sid=session_id("other")))),
    ("role", encode(msg(role="slave"))),
    ("nonfinite", encode(msg(packet=Packet(math.nan, 0.0, 0.0)))),
    ("nonfinite", encode(msg(packet=Packet(0.0, 0.0, 0.0, 0.0, 0.0, -math.inf)))),
])
def test_each_rejection_is_counted(kind, data):
    d = Decoder("pair-1", "master")
    assert d.decode(data) is None
    assert d.rejections[kind] == 1
    assert sum(d.rejections.values()) == 1
    assert d.accepted == 0


def test_version_rejected_even_with_valid_crc():
    body = bytearray(encode(msg())[:104])
    struct.pack_into("<H", body, 4, 2)
    d = Decoder("pair-1", "master")
    assert d.decode(bytes(body) + struct.pack("<I", zlib.crc32(body))) is None
    assert d.rejections["version"] == 1


def test_stale_and_duplicate_sequence_numbers():
    d = Decoder("pair-1", "master")
    assert d.decode(encode(msg(seq=10))) is not None
    assert d.decode(encode(msg(seq=10))) is None
    assert d.decode(encode(msg(seq=9))) is None
    assert d.decode(encode(msg(seq=0))) is None
    assert d.rejections["stale"] == 3
    assert d.decode(encode(msg(seq=12))).seq == 12


def test_not_bytes_is_rejected_not_raised():
    d = Decoder("pair-1", "master")
    assert d.decode(None) is None
    assert d.decode(12) is None  # bytes(12) would be 12 zero bytes: still the wrong size
    assert d.rejections["size"] == 2


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_raise_never_accept(data):
    d = Decoder("pair-1", "master")
    assert d.decode(data) is None
    assert sum(d.rejections.values()) == 1


values = st.floats(allow_nan=False, allow_infinity=False)
u64 = st.integers(0, wire.U64_MAX)


@settings(max_examples=300, deadline=None)
@given(seq=st.integers(1, wire.U64_MAX), send=u64, eseq=u64, esend=u64, hold=u64,
       vals=st.tuples(values, values, values, values, values, values),
       flags=st.integers(0, 2**32 - 1), role=st.sampled_from(["master", "slave"]))
def test_round_trip_property(seq, send, eseq, esend, hold, vals, flags, role):
    m = Message(role, SID, seq, send, eseq, esend, hold, Packet(*vals), flags)
    got = Decoder("pair-1", role).decode(encode(m))
    assert got == m


@settings(max_examples=500, deadline=None)
@given(seq=st.integers(1, 2**40), vals=st.tuples(values, values, values),
       edits=st.lists(st.tuples(st.integers(0, wire.SIZE - 1), st.integers(0, 255)),
                      min_size=1, max_size=8),
       cut=st.one_of(st.none(), st.integers(0, 2 * wire.SIZE)))
def test_mutated_message_is_rejected(seq, vals, edits, cut):
    good = encode(msg(seq=seq, packet=Packet(*vals)))
    bad = bytearray(good)
    for pos, byte in edits:
        bad[pos] = byte
    if cut is not None:
        bad = (bad + bytes(wire.SIZE))[:cut]
    d = Decoder("pair-1", "master")
    got = d.decode(bytes(bad))
    if bytes(bad) == good:
        assert got is not None
    else:
        assert got is None
        assert sum(d.rejections.values()) == 1
