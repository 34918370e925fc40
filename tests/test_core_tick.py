"""The crate's tick (`common._core.Tick`, common/core/src/bindings_tick.rs), what a process's loop
calls once a tick: the side's step, the instability guard, the tick record and the message to
publish in one call. It runs the same crate code as the step, the guard and the link's encoder
called one after the other, so on the same inputs every output is the same bit for bit, the
record it makes encodes to the same log bytes as the one `SideLoop.record` makes from their
outputs (tests/test_replay.py replays logs), and the message is the encoder's bytes of the
same packet and flags."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from common import _core
from common.config import load_config
from common.control import guard as gd
from common.control import side as sd
from common.log.mcaplog import encode
from common.packet import Packet, Received, tick_flags
from common.runtime.records import TickRecord
from common.runtime.shell import COMPUTE_US, PHASE_FLAGS, T_S, TX_SEQ, SideLoop
from master_side.role import MASTER
from sim.batch.arm import arm_overrides
from slave_side.role import SLAVE
from transport.wire import Encoder

pytestmark = pytest.mark.pure
NAN = math.nan


def inputs(k: int, joints: int, rng: np.random.Generator) -> tuple:
    """Tick k's measurements, truth and remote sample: none for the first ticks, then one that
    swings hard enough for the guard to trip in a few hundred ticks, now and then a stale one."""
    def v(scale: float):
        x = rng.normal(0.0, scale, joints)
        return float(x[0]) if joints == 1 else x
    x1, x2 = v(1.0), v(10.0)
    truth = {"x": x1, "v": x2, "f_ext": v(0.1), "x_h": NAN if k % 2 else v(1.0)}
    if k % 5 == 0:
        del truth["x_h"]                 # an actuator may have no operator target at all
    if k < 5:
        return x1, x2, truth, None, None
    swing = 30.0 * (-1.0) ** k
    rp = Packet(v(1.0) + swing, v(10.0), v(0.2), v(0.1), 0.0, v(0.1))
    return x1, x2, truth if k % 7 else None, rp, 0.5 if k % 97 == 0 else 0.001 * (k % 3)


@pytest.mark.parametrize("joints,role", [(1, MASTER), (1, SLAVE), (8, SLAVE), (16, MASTER)])
def test_the_crates_tick_is_the_step_the_guard_and_the_record_in_one_call(joints, role):
    cfg = load_config(None, [*arm_overrides(joints), "runtime.guard_window_s=0.05"])
    p, gp = sd.side_params(cfg, role), gd.guard_params(cfg)
    encoder = Encoder(role.name, 7, b"k" * 32)
    tick = _core.Tick(p.core, gd.guard_core(gp), encoder, PHASE_FLAGS)
    x0 = 0.0 if joints == 1 else np.zeros(joints)
    s1 = s2 = sd.side_init(p, x0, x0)
    g1, g2 = gd.guard_init(), tick.guard_init()
    link = SimpleNamespace(playout=SimpleNamespace(late=3, behind=1), newest_seq=41)
    rng = np.random.default_rng(joints)
    trips = 0
    for k in range(400):
        x1, x2, truth, rp, age = inputs(k, joints, rng)
        missed = 2 if k % 50 == 49 else 0
        s1, out = sd.side_step(p, s1, x1, x2, rp, age, missed)
        g1, why = gd.guard_step(gp, g1, out.u)
        rx = None if rp is None else Received(rp, k - 2, 0, age, 0, 0, 0)
        head = (k + 1, 10**12 + k, k, 10**12 - 5, 300, 11, 0 if k < 3 else 12)
        flags = (1 << 16 if k % 11 == 0 else 0) | tick_flags(k)
        s2, g2, u, packet, data, event, tripped, rec = tick.run(
            s2, g2, x1, x2, truth, rx, missed, k, link.newest_seq, link.playout, 12.5, 10**15 + k,
            head, flags)
        assert np.array_equal(u, out.u) and event == out.event
        assert all(np.array_equal(a, b) for a, b in zip(packet, out.packet)) and len(packet) == 6
        # the message: the link's encoder's bytes of that packet, with the new phase's flags
        assert data == encoder.encode(*head[:5], out.packet, flags | PHASE_FLAGS[s1.phase], *head[5:])
        assert (s2.phase, s2.gain) == (s1.phase, s1.gain)
        assert tripped == bool(why)
        if tripped:
            trips += 1
            assert gd.guard_reasons(gp, g2.values()) == why
        # the record SideLoop.record makes of the step's output, and the crate's filled in as
        # the shell fills it; the log holds the same bytes of both
        loop = SimpleNamespace(link=link, n=k, exp_tick=k - 10 if k >= 10 else None, dt=1e-3,
                               joints=joints)
        loop.exp_time = lambda lp=loop: SideLoop.exp_time(lp)
        loop.arm_record = lambda r, lp=loop: SideLoop.arm_record(lp, r)
        fb = SimpleNamespace(position=x1, velocity=x2)
        t_start = 0
        old = SideLoop.record(loop, fb, truth, rx, s1, out, missed, 7 + k, t_start, t_start)
        rec[T_S] = loop.exp_time() if loop.exp_tick is not None else -1.0
        rec[TX_SEQ], rec[COMPUTE_US] = 7 + k, old.compute_us
        rec = tuple.__new__(TickRecord, rec)
        rec = rec._replace(lateness_us=old.lateness_us, deadline_ns=old.deadline_ns)
        assert encode(rec) == encode(old), k
        if joints > 1:      # an arm's per-joint fields are contiguous rows (the encoder's need)
            assert all(isinstance(v, np.ndarray) and v.flags.c_contiguous
                       for v in (rec.x1, rec.u, rec.remote_x1, rec.dissipated))
    assert trips > 0                    # the swinging remote drove the guard to trip


def test_a_guard_that_is_off_never_trips_and_keeps_its_state():
    cfg = load_config(None, ["runtime.guard_window_s=0"])
    p = sd.side_params(cfg, MASTER)
    tick = _core.Tick(p.core, gd.guard_core(gd.guard_params(cfg)))
    s, g = sd.side_init(p, 0.0, 0.0), tick.guard_init()
    for k in range(50):
        rx = Received(Packet(80.0, 0.0, 0.0, 0.0, 0.0, 0.0), k, 0, 0.0, 0, 0, 0)
        s, g, u, _, data, _, tripped, _ = tick.run(s, g, 0.0, 0.0, None, rx, 0, k, k,
                                                   SimpleNamespace(late=0, behind=0), 0.0, k)
        assert not tripped and data is None         # no encoder, no header: no message
    assert g.values() == (0, 0.0, 0.0, 0.0, 0.0, 0.0) and abs(u) == cfg.bilateral.u_max
