"""Link emulation and the in-process link, on a simulated clock (no wall-clock timing)."""

import numpy as np
import pytest

from common.packet import Packet
from common.config import load_config
from common.errors import ConfigError, LinkError
from transport.channel import delay_samples, newest_received, sample_delays_s, sample_losses
from transport.emulation import BLOCK
from link_support import no_leaks  # noqa: F401  (fixture)
from transport.link import Received, inproc_pair, open_link, open_links
from transport.wire import Message, encode, session_id

pytestmark = pytest.mark.system

MS = 1_000_000
N = 10_000


def run(cfg, n=N, both=False):
    """1 kHz exchange for n ticks; per tick the slave's newest (seq, age)."""
    seqs, ages = np.zeros(n, dtype=np.int64), np.full(n, np.nan)
    with inproc_pair(cfg) as (m, s):
        for k in range(n):
            now = k * MS
            # the slave first: the master's first message already echoes the slave's epoch,
            # so the slave uses every master message from seq 1 (the link's pairing)
            s.publish(Packet(-float(k), 0.0, 0.0), now_ns=now)
            m.publish(Packet(float(k), 0.0, 0.0), now_ns=now)
            r = s.newest(now_ns=now)
            m.newest(now_ns=now)
            if r is not None:
                seqs[k], ages[k] = r.seq, r.age_s
                assert r.packet.x1 == r.seq - 1     # values belong to their seq
        return seqs, ages, s.stats(), m.stats()


def cfg_of(*sets):
    return load_config(None, list(sets))


def test_bernoulli_loss_is_seen():
    _, _, st, _ = run(cfg_of("link.m2s.loss=0.1", "link.seed=3"))
    assert st["injected"]["dropped"] > 0
    assert abs(st["loss"] - 0.10) <= 0.015
    assert abs(st["injected"]["loss"] - 0.10) <= 0.015
    # every drop is one missing seq, except drops before the first or after the last delivery
    assert 0 <= st["injected"]["dropped"] - st["gap_missing"] <= 3


def test_fixed_delay_is_the_age_of_the_newest_sample():
    seqs, ages, st, mst = run(cfg_of("link.delay_ms=20"))
    steady = ages[25:]
    assert np.all(np.abs(steady - 0.020) <= 0.002)
    assert abs(st["one_way_ms"]["p50"] - 20.0) <= 2.0
    assert abs(st["one_way_ms"]["p99"] - 20.0) <= 2.0
    # both directions delayed 20 ms: the echo fields see a 40 ms round trip on both sides
    assert abs(st["rtt_ms"]["p50"] - 40.0) <= 2.0
    assert abs(mst["rtt_ms"]["p50"] - 40.0) <= 2.0
    assert st["loss"] == 0.0 and st["gaps"] == 0
    assert seqs[19] == 0 and seqs[20] == 1      # the first packet is usable 20 samples later


def test_unshared_clock_estimates_age_from_round_trip():
    # Ages from time since delivery + smoothed RTT / 2, not from the remote's send times
    # (the in-process pair shares one simulated clock, so both must agree here).
    cfg = cfg_of("link.delay_ms=20", "link.shared_clock=false")
    with inproc_pair(cfg) as (m, s):
        for k in range(200):
            now = k * MS
            m.publish(Packet(0.0, 0.0, 0.0), now_ns=now)
            s.publish(Packet(0.0, 0.0, 0.0), now_ns=now)
            m.newest(now_ns=now)
            r = s.newest(now_ns=now)
        st = s.stats()
    assert r.age_s == pytest.approx(0.020, abs=0.002)
    assert st["one_way_from"] == "rtt/2"
    assert abs(st["one_way_ms"]["p50"] - 20.0) <= 2.0
    assert abs(st["rtt_ms"]["p50"] - 40.0) <= 2.0


def test_gilbert_elliott_mean_burst_length():
    # Burst lengths are geometric with mean L = 3 (std √6 ≈ 2.45). At 10 % loss over 10,000
    # packets there are ≈ 330 bursts, so the mean burst has a standard error ≈ 0.13; ±0.6 is
    # ≈ 4.5 standard errors. Independent losses at the same rate would give bursts of ≈ 1.1.
    _, _, st, _ = run(cfg_of("link.m2s.loss=0.1", "link.m2s.loss_model=\"gilbert_elliott\"",
                             "link.m2s.burst_length=3", "link.seed=5"))
    assert st["gaps"] > 150
    assert abs(st["gap_mean"] - 3.0) <= 0.6
    assert abs(st["loss"] - 0.10) <= 0.03
    _, _, st_b, _ = run(cfg_of("link.m2s.loss=0.1", "link.seed=5"))
    assert st_b["gap_mean"] < 1.3


def test_same_semantics_as_the_simulator_exchange():
    """Jitter reorders, losses drop: the newest seq per tick is channel.newest_received's."""
    cfg = cfg_of("link.m2s.delay_ms=3", "link.m2s.jitter_ms=7", "link.m2s.loss=0.2",
                 "link.m2s.loss_model=\"gilbert_elliott\"", "link.m2s.burst_length=2",
                 "link.seed=11")
    n = 3000
    seqs, _, st, _ = run(cfg, n)
    rng = np.random.default_rng([11, 0])
    ch = cfg.link.m2s
    d = delay_samples(sample_delays_s(rng, BLOCK, ch), 1e-3)[:n]
    lost = sample_losses(rng, BLOCK, ch)[:n]
    expect = newest_received(np.arange(n) + d, lost, n) + 1    # packet index k is seq k + 1
    assert np.array_equal(seqs, expect)
    assert st["reordered"] > 0                       # jitter did deliver older after newer


def test_garbage_only_moves_rejection_counters():
    cfg = cfg_of("link.session=\"s1\"")
    clean = run(cfg, 200)[2]
    with inproc_pair(cfg) as (m, s):
        foreign = Message("master", session_id("s2"), 10**9, 0, 0, 0, 0, Packet(9e9, 9e9, 9e9))
        for k in range(200):
            now = k * MS
            s.publish(Packet(0.0, 0.0, 0.0), now_ns=now)
            m.publish(Packet(float(k), 0.0, 0.0), now_ns=now)
            s.receive_bytes(b"\x00" * (k % 100), now)
            # signed with the pair's key (the tests' $TELEOP_LINK_KEY, or none), so the checks
            # after the MAC are what rejects them
            s.receive_bytes(encode(foreign, s._key), now)
            s.receive_bytes(encode(foreign._replace(session_id=session_id("s1"), role="slave"),
                                   s._key), now)
            s.receive_bytes(encode(foreign._replace(session_id=session_id("s1")), b"k" * 32), now)
            r = s.newest(now_ns=now)
            assert r.packet.x1 == r.seq - 1
        st = s.stats()
    assert st["rejections"]["session"] == 200 and st["rejections"]["role"] == 200
    assert st["rejections"]["size"] == 200 and st["rejections"]["mac"] == 200
    for key in ("rx", "delivered", "newest_seq", "loss", "gaps"):
        assert st[key] == clean[key], key


def test_stats_reset_and_received_fields():
    with inproc_pair(cfg_of("link.session=\"r\"")) as (m, s):
        assert s.newest(now_ns=0) is None
        s.publish(Packet(0.0, 0.0, 0.0), now_ns=0)   # pairs: the master then echoes its epoch
        m.publish(Packet(1.0, 2.0, 3.0, 4.0, 5.0, 6.0), flags=3, now_ns=1 * MS)  # safe, timeout
        r = s.newest(now_ns=3 * MS)
        assert isinstance(r, Received)
        assert (r.packet, r.seq, r.send_ns, r.flags) == (Packet(1.0, 2.0, 3.0, 4.0, 5.0, 6.0), 1,
                                                         1 * MS, 3)
        assert r.age_s == pytest.approx(0.002)
        assert s.stats(reset=True)["rx"] == 1
        assert s.stats()["rx"] == 0
        m.publish(Packet(0.0, 0.0, 0.0), now_ns=4 * MS)
        m.publish(Packet(0.0, 0.0, 0.0), now_ns=5 * MS)
        assert s.stats()["rx"] == 2 and s.stats()["loss"] == 0.0


def test_open_close_and_errors():
    cfg = cfg_of("link.session=\"t\"")
    with pytest.raises(ConfigError, match="inproc, zenoh"):
        open_link("carrier-pigeon", cfg, "master")
    with pytest.raises(ConfigError, match="'boss'"):
        open_link("inproc", cfg, "boss")
    a = open_link("inproc", cfg, "master")
    with pytest.raises(LinkError, match="already has a master"):
        open_link("inproc", cfg, "master")
    a.close()
    a.close()
    with pytest.raises(LinkError, match="closed"):
        a.publish(Packet(0.0, 0.0, 0.0))
    with open_link("inproc", cfg, "slave") as b:
        with pytest.raises(LinkError, match="cannot encode"):
            b.publish(Packet(0.0, 0.0, 0.0), flags=-1)
    assert b.closed and not open_links()


def test_a_restarted_end_is_a_new_peer_and_an_old_epoch_is_rejected():
    from transport.link import InProcessLink
    cfg = cfg_of("link.session=\"re\"")
    m = InProcessLink(cfg, "master")
    try:
        s1 = InProcessLink(cfg, "slave")
        for k in range(1, 50):
            s1.publish(Packet(0.0, 0.0, 0.0), now_ns=k * MS)
            m.publish(Packet(0.0, 0.0, 0.0), now_ns=k * MS)
        r = m.newest(now_ns=50 * MS)
        assert r is not None and r.epoch == s1.epoch
        old = []
        s1._send = lambda data, now: old.append(data)   # keep the old slave's next message
        s1.publish(Packet(0.0, 0.0, 0.0), now_ns=50 * MS)
        s1.close()
        s2 = InProcessLink(cfg, "slave")                # a new process: a newer epoch
        assert s2.epoch > s1.epoch
        s2.publish(Packet(0.0, 0.0, 0.0), now_ns=60 * MS)   # seq 1, echoes no epoch yet
        st = m.stats()
        assert st["peer_restarts"] == 1 and st["peer_epoch"] == s2.epoch
        assert m.newest(now_ns=60 * MS) is None         # not paired with the new one yet
        m.publish(Packet(0.0, 0.0, 0.0), now_ns=61 * MS)    # echoes s2's epoch
        s2.publish(Packet(0.0, 0.0, 0.0), now_ns=62 * MS)   # now echoes m's
        r = m.newest(now_ns=62 * MS)
        assert r is not None and r.seq == 2 and r.epoch == s2.epoch
        m.receive_bytes(old[0], 63 * MS)                # the old process's traffic, replayed
        assert m.stats()["rejections"]["epoch"] == 1 and m.newest(now_ns=63 * MS).seq == 2
        assert s2.newest(now_ns=62 * MS) is not None
        s2.close()
    finally:
        m.close()


def test_implausible_states_are_rejected_and_named_as_the_cause_of_a_loss():
    # max speed 100 deg/s: 1 deg per 1 ms sample is ten times too fast
    cfg = cfg_of("link.session=\"pl\"", "link.max_remote_speed_deg_s=100",
                 "link.max_remote_force=5")
    with inproc_pair(cfg) as (m, s):
        for k in range(10):
            s.publish(Packet(0.0, 0.0, 0.0), now_ns=k * MS)
            m.publish(Packet(0.01 * k, 10.0, 1.0), now_ns=k * MS)
        assert s.newest(now_ns=10 * MS).seq == 10 and s.loss_cause() == ""
        for k in range(10, 30):
            s.publish(Packet(0.0, 0.0, 0.0), now_ns=k * MS)
            # ten jumps of whole degrees, then ten plausible positions with too large a force
            bad = Packet(float(k), 10.0, 1.0) if k < 20 else Packet(0.09, 0.0, 6.0)
            m.publish(bad, now_ns=k * MS)
        st = s.stats()
        assert st["rejections"]["speed"] == 10 and st["rejections"]["force"] == 10
        assert s.newest(now_ns=30 * MS).seq == 10       # nothing implausible became the state
        assert s.loss_cause() == "; 20 messages rejected since the last accepted (speed 10, force 10)"


def test_an_unpaired_epoch_before_the_real_peer_is_no_restart():
    """A receiver started while an earlier run is replayed at it takes that run's epoch first;
    it never pairs with it, and the real (newer) peer then is no restart."""
    cfg = cfg_of("link.session=\"un\"")
    recorded = []
    with inproc_pair(cfg) as (m1, s1):
        s1.publish(Packet(0.0, 0.0, 0.0), now_ns=0)
        s1._send = lambda data, now: recorded.append(data)
        for k in range(1, 5):
            m1.publish(Packet(0.0, 0.0, 0.0), now_ns=k * MS)
            s1.publish(Packet(0.0, 0.0, 0.0), now_ns=k * MS)    # paired with m1: echoes m1
    with inproc_pair(cfg) as (m2, s2):
        for k, data in enumerate(recorded):
            m2.receive_bytes(data, (10 + k) * MS)
        assert m2.newest(now_ns=20 * MS) is None and m2.stats()["unpaired"] == len(recorded)
        s2.publish(Packet(0.0, 0.0, 0.0), now_ns=21 * MS)      # the real peer, a newer epoch
        m2.publish(Packet(0.0, 0.0, 0.0), now_ns=22 * MS)
        s2.publish(Packet(0.0, 0.0, 0.0), now_ns=23 * MS)
        r = m2.newest(now_ns=23 * MS)
        assert r is not None and r.epoch == s2.epoch
        assert m2.stats()["peer_restarts"] == 0
