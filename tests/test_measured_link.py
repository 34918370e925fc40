"""The simulator on a given link (`sim.batch.experiment.Link`), and the link a pair's logs measured
(`sim.logs.metrics.measured_link`): what the eight-joint demo compares its processes with."""

import numpy as np
import pytest

from common.config import load_config
from common.errors import LogError
from sim.batch.experiment import Link, _channel_tables, run, run_batch
from sim.logs.metrics import measured_link

pytestmark = pytest.mark.system

DT = 1e-3


def test_a_given_link_that_is_the_drawn_one_gives_the_drawn_run():
    cfg = load_config(overrides=["sim.duration_s=7", "link.m2s.delay_ms=2", "link.s2m.delay_ms=1",
                                 "link.m2s.jitter_ms=3", "link.loss=0.1"])
    n = 7000
    m2s = _channel_tables([cfg], "m2s", n, DT)[0][:, 0]      # one run: its column is 0
    s2m = _channel_tables([cfg], "s2m", n, DT)[0][:, 0]
    drawn = run(cfg, record=True)
    given = run_batch([cfg], record=True, links=[Link(m2s=m2s, s2m=s2m)])[0]
    assert given.metrics == drawn.metrics
    assert np.array_equal(given.traces["x_s"], drawn.traces["x_s"])


def test_a_link_five_samples_late_is_a_five_ms_delay_and_changes_the_run():
    n = 7000
    late = Link(m2s=np.arange(n) - 5, s2m=np.arange(n) - 5)
    # the same configuration (its delay mode and metrics read the configured delay), given an
    # ideal link: the run at a given link is the one at the configured delay
    cfg = load_config(overrides=["sim.duration_s=7", "link.delay_ms=5"])
    given = run_batch([cfg], links=[late])[0].metrics
    assert given == run(cfg).metrics
    ideal = run_batch([cfg], links=[Link(m2s=np.arange(n) - 1, s2m=np.arange(n) - 1)])[0].metrics
    assert given["max_sync_error_deg"] > 1.1 * ideal["max_sync_error_deg"]


def test_a_table_is_cut_held_past_its_end_and_never_ahead_of_its_sample():
    lk = Link(m2s=np.array([-1, 0, 5, 2]), s2m=np.array([], dtype=np.int64))
    assert lk.table("m2s", 6).tolist() == [-1, 0, 2, 2, 2, 2]
    assert lk.table("m2s", 2).tolist() == [-1, 0]
    assert lk.table("s2m", 3).tolist() == [-1, -1, -1]


def test_an_arm_runs_every_joint_on_its_link():
    cfg = load_config(overrides=["joints=2", "sim.duration_s=7"])
    n = 7000
    ideal = run_batch([cfg], links=[Link(m2s=np.arange(n) - 1, s2m=np.arange(n) - 1)])[0]
    late = run_batch([cfg], links=[Link(m2s=np.arange(n) - 8, s2m=np.arange(n) - 8)])[0]
    for a, b in zip(ideal.joint_metrics, late.joint_metrics):
        assert b["max_sync_error_deg"] > a["max_sync_error_deg"]


class _Log:
    wall_offset_ns = 0          # log times on CLOCK_MONOTONIC, as logs before wall clocks

    def __init__(self, topic, ticks, boot="boot-1"):
        self.topic, self.ticks = topic, ticks
        self.metadata = {"run": {"boot_id": boot}}

    def arrays(self, topic, joint=None):
        return self.ticks if topic == self.topic else {}


def _pair(n_steps, missed_master=(), pre_start=5, start_lag=2.0, delivery=0.5, slave_clock_ns=0.0,
          boots=("boot-1", "boot-1")):
    """A pair on one physical clock in periods: master sample n at time n, the slave's sample k
    at k + `start_lag`, each packet usable `delivery` of a period after it is sent; the slave
    ticks `pre_start` times before its clock starts (t_s = −1). Log times in ns, the slave's
    on a clock `slave_clock_ns` ahead."""
    mt = [n for n in range(n_steps) if n not in missed_master]
    sent = set(mt)

    def slave_seq(k):                   # the slave's tx_seq of its sample k (pre-start: k < 0)
        return k + pre_start + 1 if k + pre_start >= 0 else 0

    def master_used(n):                 # the newest slave packet usable by time n
        return slave_seq(int(np.floor(n - start_lag - delivery + 1e-9)))

    def slave_used(k):                  # the newest master packet sent and usable by k + lag
        n = int(np.floor(k + start_lag - delivery + 1e-9))
        while n >= 0 and n not in sent:
            n -= 1
        return n + 1 if n >= 0 else 0
    ns = DT * 1e9
    master = {"t_s": np.array(mt, float) * DT, "tx_seq": np.array(mt, float) + 1,
              "log_time_ns": np.array(mt, float) * ns,
              "remote_seq": np.array([master_used(n) for n in mt], float)}
    ks = list(range(-pre_start, n_steps))
    slave = {"t_s": np.array([k * DT if k >= 0 else -1.0 for k in ks]),
             "tx_seq": np.array([slave_seq(k) for k in ks], float),
             "log_time_ns": np.array([(k + start_lag) * ns + slave_clock_ns for k in ks]),
             "remote_seq": np.array([slave_used(k) for k in ks], float)}
    return _Log("/master/tick", master, boots[0]), _Log("/slave/tick", slave, boots[1])


def test_the_measured_link_puts_the_slave_on_the_masters_clock():
    n = 300
    lk = measured_link(*_pair(n, missed_master={100}), DT, n)
    m2s, s2m = lk.table("m2s", n), lk.table("s2m", n)
    # one sample each way: the slave's two samples of lateness moved onto its clock
    expect_m2s = np.arange(n) - 1
    expect_m2s[101] = 99                # master sample 100 was never sent
    expect_s2m = np.arange(n) - 1
    expect_s2m[100] = 98                # the master's loop missed sample 100: it held its packet
    assert m2s[3:].tolist() == expect_m2s[3:].tolist()
    assert s2m[4:].tolist() == expect_s2m[4:].tolist()
    assert (m2s[:3] < np.arange(3)).all() and (s2m[:4] <= 2).all()


@pytest.mark.parametrize("lag", [0.0, 1.0, 2.3, 2.7, -1.4, 4.0])
def test_each_slave_sample_goes_to_the_master_sample_nearest_it(lag):
    """Quick delivery (0.2 of a period), the slave's clock a fraction of a sample off: the slave's
    sample k is the master's round(k + lag), and each side holds what had reached it by then."""
    n, d = 200, 0.2
    lk = measured_link(*_pair(n, start_lag=lag, delivery=d), DT, n)
    theta = int(np.round(lag))
    t = np.arange(n)
    # the slave at the simulator's sample t (its own t − θ, time t − θ + lag) holds the newest
    # master sample sent by then; the master at t the newest slave sample, on the slave's t + θ
    want_m2s = np.floor(t - theta + lag - d + 1e-9).astype(int)
    want_s2m = np.floor(t - lag - d + 1e-9).astype(int) + theta
    ok = slice(12, n - 12)
    assert lk.table("m2s", n)[ok].tolist() == want_m2s[ok].tolist(), lag
    assert lk.table("s2m", n)[ok].tolist() == want_s2m[ok].tolist(), lag
    assert ((t - lk.table("m2s", n))[ok] >= 0).all() and ((t - lk.table("s2m", n))[ok] >= 0).all()


def test_on_two_hosts_the_clocks_are_put_together_from_the_packets():
    # another boot: log times do not compare; the slave's clock 3.6 s ahead of the master's
    n = 200
    m, s = _pair(n, start_lag=2.0, delivery=0.5, slave_clock_ns=3.6e9, boots=("a", "b"))
    lk = measured_link(m, s, DT, n)
    for direction in ("m2s", "s2m"):
        assert (np.arange(n) - lk.table(direction, n))[12:].tolist() == [1] * (n - 12), direction


def test_a_tick_that_held_nothing_is_not_matched_to_a_tick_that_sent_nothing():
    n = 50
    m, s = _pair(n)
    m.ticks["remote_seq"][:20] = np.nan          # the master held nothing yet ...
    s.ticks["tx_seq"][5:10] = np.nan             # ... and the slave's first samples sent nothing
    t = measured_link(m, s, DT, n).table("s2m", n)
    assert (t[:20] == -1).all() and (t[20:] >= 0).all()


def test_logs_with_no_packet_used_have_no_link_to_measure():
    m, s = _pair(50)
    s.ticks["remote_seq"][:] = 0
    with pytest.raises(LogError, match="no packet"):
        measured_link(m, s, DT, 50)
