"""The start handshake (transport.link `handshake`, common.runtime.handshake `await_peer`) on
in-process links: a side counts its peer as authenticated only on a message under the pair's
key that echoes its own epoch; hellos carry no state; another key is a refusal naming the key;
a recording of an earlier run proves nothing. The processes over CAN: tests/test_link_security.py."""

from __future__ import annotations

import threading
import time
import uuid

import pytest

from common.config import load_config
from common.errors import ConfigError, LinkTimeout
from common.packet import Packet
from common.runtime.handshake import await_peer
from common.runtime.signals import StopFlag
from transport import wire
from transport.auth import write_key
from transport.link import InProcessLink, REFUSAL_AFTER_S

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]


def cfg_with_key(tmp_path, name: str, session: str, *sets: str):
    key = tmp_path / name
    if not key.exists():
        write_key(str(key))
    return load_config(None, [f'link.key_file="{key}"', f"link.session={session}", *sets])


@pytest.fixture
def session():
    return "hs-" + uuid.uuid4().hex[:8]


def pair(tmp_path, session, master_key="k", slave_key="k", *sets):
    m = InProcessLink(cfg_with_key(tmp_path, master_key, session, *sets), "master")
    s = InProcessLink(cfg_with_key(tmp_path, slave_key, session, *sets), "slave")
    return m, s


def test_two_waiting_sides_authenticate_each_other_and_hellos_carry_no_state(tmp_path, session):
    m, s = pair(tmp_path, session)
    with m, s:
        rounds = 0
        while not (m.peer_authenticated and s.peer_authenticated):
            m.handshake()
            s.handshake()
            rounds += 1
            assert rounds <= 3, (m.stats(), s.stats())
        # hellos are never a remote state, and they are not the reference of the speed check:
        # the first state far from their zeros is accepted
        assert m.newest() is None and s.newest() is None
        assert m.stats()["hellos"] >= 1 and s.stats()["hellos"] >= 1
        s.publish(Packet(170.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        got = m.newest()
        assert got is not None and got.packet.x1 == 170.0
        assert sum(m.stats()["rejections"].values()) == 0


def test_a_side_in_its_loop_authenticates_a_new_side_with_its_next_state(tmp_path, session):
    m, s = pair(tmp_path, session)
    with m, s:
        state = Packet(10.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        m.publish(state)                 # the master runs in its loop, not yet paired
        # the slave heard the master, which has not heard this slave; its hello echoes the
        # master's epoch: the master knows the slave now
        assert not s.handshake() and m.peer_authenticated
        m.publish(state)                 # echoes the slave's epoch now
        assert s.handshake()
        assert m.stats()["hellos"] == 2 and m.newest() is None


def test_another_key_is_a_refusal_naming_the_key_and_authenticates_nothing(tmp_path, session):
    m, s = pair(tmp_path, session, "k1", "k2")
    with m, s:
        for _ in range(5):
            m.handshake()
            s.handshake()
        assert not m.peer_authenticated and not s.peer_authenticated
        assert s.stats()["rejections"]["mac"] == 5 and m.stats()["rejections"]["mac"] == 5
        assert s.refusal(0.5 * REFUSAL_AFTER_S) == ""          # a run, not one message
        line = s.refusal(REFUSAL_AFTER_S)
        assert "link.key_file" in line and "TELEOP_LINK_KEY" in line and "\n" not in line


def test_a_recording_of_an_earlier_run_proves_nothing(tmp_path, session):
    """Genuine messages under the key, from an earlier run of the pair: each echoes that run's
    slave epoch, never the epoch a new slave draws at its start."""
    cfg = cfg_with_key(tmp_path, "k", session)
    key = (tmp_path / "k").read_text().strip()
    early = InProcessLink(cfg, "slave")
    early.close()
    sid = wire.session_id(session)
    old_master = wire.new_epoch()
    recording = [wire.encode(wire.Message("master", sid, seq, seq * 1000, seq - 1, 0, 0,
                                          Packet(1.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0, old_master,
                                          early.epoch), bytes.fromhex(key))
                 for seq in range(1, 50)]
    s = InProcessLink(cfg, "slave")
    with s:
        for data in recording:
            s.receive_bytes(data)
        assert not s.handshake()
        st = s.stats()
        assert st["rx"] == len(recording) and st["unpaired"] == len(recording)
        assert s.refusal(REFUSAL_AFTER_S) == "" and s.newest() is None


def test_a_hello_of_a_new_process_is_a_restart_but_moves_nothing(tmp_path, session):
    m, s = pair(tmp_path, session)
    with m, s:
        while not (m.peer_authenticated and s.peer_authenticated):
            m.handshake()
            s.handshake()
        s.publish(Packet(5.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        m.publish(Packet(0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        s.publish(Packet(5.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        assert m.newest() is not None
        s.close()
        s2 = InProcessLink(cfg_with_key(tmp_path, "k", session), "slave")   # restarted
        with s2:
            s2.handshake()
            # the old peer is forgotten; the new one's hello is no state
            assert m.newest() is None and m.stats()["peer_restarts"] == 1
            m.publish(Packet(0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            assert s2.handshake()


def test_await_peer_ends_on_each_of_its_ways(tmp_path, session):
    stop = StopFlag()
    cfg = cfg_with_key(tmp_path, "k", session, "runtime.wait_for_peer_s=0.05")
    with InProcessLink(cfg, "master") as alone:
        with pytest.raises(LinkTimeout, match="runtime.wait_for_peer_s"):
            await_peer("master", cfg, alone, stop)
        stop.set("SIGTERM")
        assert await_peer("master", cfg, alone, stop) is None
    m, s = pair(tmp_path, session, "k1", "k2", "runtime.wait_for_peer_s=30")
    with m, s:
        for _ in range(3):
            s.handshake()               # a slave under another key announces itself
        with pytest.raises(ConfigError, match=r"master: .*failed authentication.*link.key_file"):
            await_peer("master", load_config(None, ["runtime.wait_for_peer_s=30"]), m, StopFlag())
    m, s = pair(tmp_path, session, "k", "k")
    with m, s:
        done = threading.Event()

        def waiting_slave():            # the other side, waiting too: a hello every 5 ms
            for _ in range(2000):
                if s.handshake() and done.is_set():
                    return
                time.sleep(0.005)
        t = threading.Thread(target=waiting_slave, daemon=True)
        t.start()
        try:
            ok_cfg = load_config(None, ["runtime.wait_for_peer_s=30"])
            assert await_peer("master", ok_cfg, m, StopFlag()) is not None
            assert m.peer_authenticated and m.newest() is None
        finally:
            done.set()
            t.join(15)
        assert s.peer_authenticated
