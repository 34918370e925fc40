"""Zenoh's own threads get the configured real-time priority, also those started on connect."""

import os
import time

import pytest

from common.packet import Packet
from common.config import load_config
from common.runtime.pacer import ThreadPriority
from transport.ports import free_port
from transport.link import open_link
from transport.zenoh_link import ZENOH_THREAD_PREFIXES

pytestmark = pytest.mark.system


def zenoh_threads():
    out = {}
    for t in os.listdir("/proc/self/task"):
        try:
            name = open(f"/proc/self/task/{t}/comm").read().strip()
        except OSError:
            continue
        if name.startswith(("rx-", "tx-", "net-")):
            out[int(t)] = name
    return out


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root (CI is)")
def test_zenoh_threads_started_on_connect_are_raised_too():
    port = free_port()
    ep = f'["tcp/127.0.0.1:{port}"]'
    base = ['zenoh.scouting="off"', 'link.session="prio"']
    m_cfg = load_config(None, [*base, f"zenoh.listen={ep}"])
    s_cfg = load_config(None, [*base, f"zenoh.connect={ep}"])
    with open_link("zenoh", m_cfg, "master") as m:
        prio = ThreadPriority(3, ZENOH_THREAD_PREFIXES)
        first = prio.apply()                     # before the peer: the session's own threads
        with open_link("zenoh", s_cfg, "slave") as s:
            end = time.monotonic() + 10
            heard = (None, None)
            while time.monotonic() < end and None in heard:
                m.publish(Packet(1, 0, 0, 0, 0, 0))
                s.publish(Packet(2, 0, 0, 0, 0, 0))
                time.sleep(0.005)
                heard = (m.newest(), s.newest())    # both every round: a polled link pulls here
            assert m.newest() is not None and s.newest() is not None
            later = prio.apply()                 # rx/tx threads exist only now
            assert prio.apply() == 0             # each thread once
            threads = zenoh_threads()
            assert any(n.startswith("rx-") for n in threads.values())
            for tid in threads:
                assert os.sched_getscheduler(tid) == os.SCHED_FIFO, threads[tid]
                assert os.sched_getparam(tid).sched_priority == 3
            # how many of the session's own threads exist before the peer comes is Zenoh's
            # start-up timing; every one, the rx threads included, is at FIFO 3 above
            assert first + later == len(prio.done) > 0 and not prio.warning
            # the test process's own thread is untouched
            assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_a_refused_priority_is_one_warning_not_an_error(monkeypatch):
    def refuse(*a):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    prio = ThreadPriority(5, prefixes=("",))     # every thread of this process matches
    assert prio.apply() == 0
    assert "real-time priority 5 for the zenoh threads refused" in prio.warning
    assert "\n" not in prio.warning
    assert prio.apply() == 0                     # said once, not retried every second


def test_priority_zero_leaves_threads_alone(monkeypatch):
    called = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: called.append(a))
    assert ThreadPriority(0, prefixes=("",)).apply() == 0 and not called
