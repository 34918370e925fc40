"""The pure side step: supervisor phases, ramp, safe behaviour, applied command to the estimator."""

import numpy as np
import pytest

from common.packet import Packet
from common.config import load_config
from master_side.role import MASTER
from slave_side.role import SLAVE
from common.control.side import COUPLED, RAMP, SAFE, WAITING, link_timeout_s, side_init, side_params, side_step

pytestmark = pytest.mark.pure


def steps(p, s, n, remote, age, x1=0.0, x2=0.0):
    outs = []
    for _ in range(n):
        s, o = side_step(p, s, x1, x2, remote, age)
        outs.append(o)
    return s, outs


def test_waiting_then_ramp_then_coupled_then_safe_then_back():
    cfg = load_config(overrides=["runtime.ramp_s=0.01", "bilateral.delay_mode=plain"])
    p = side_params(cfg, SLAVE)
    s = side_init(p, 0.0, 0.0)
    s, _ = steps(p, s, 5, None, None)
    assert s.phase == WAITING and s.gain == 0.0
    far = Packet(1.0, 0.0, 0.5)                          # the master is 1 deg away, pushing 0.5
    s, outs = steps(p, s, 1, far, 0.001)
    assert s.phase == RAMP and outs[0].event == 1 and 0 < s.gain < 1
    s, outs = steps(p, s, 12, far, 0.001)
    assert s.phase == COUPLED and s.gain == 1.0
    assert any(o.event == 2 for o in outs)
    coupled_u = outs[-1].u
    assert coupled_u == pytest.approx(0.5 + cfg.bilateral.kp * 1.0)   # (16), slave half
    s, outs = steps(p, s, 1, far, 0.2)                   # stale: 200 ms > 50 ms
    assert s.phase == SAFE and outs[0].event == 3
    assert outs[0].u == pytest.approx(0.0)               # holding where it is, at rest
    s, outs = steps(p, s, 1, far, 0.001, x1=0.3)         # fresh again
    assert s.phase == RAMP and outs[0].event == 4


def test_gain_ramps_linearly_over_ramp_s():
    cfg = load_config(overrides=["runtime.ramp_s=0.1"])
    p = side_params(cfg, MASTER)
    s = side_init(p, 0.0, 0.0)
    gains = []
    for _ in range(120):
        s, _ = side_step(p, s, 0.0, 0.0, Packet(0.0, 0.0, 0.0), 0.001)
        gains.append(s.gain)
    assert gains[0] == pytest.approx(0.01) and gains[49] == pytest.approx(0.5)
    assert gains[99] == 1.0 and s.phase == COUPLED


def test_slave_safe_mode_holds_the_position_it_had():
    cfg = load_config(overrides=["runtime.ramp_s=0"])
    p = side_params(cfg, SLAVE)
    s = side_init(p, 0.0, 0.0)
    s, _ = steps(p, s, 3, Packet(0.0, 0.0, 0.0), 0.001, x1=2.0)
    s, outs = steps(p, s, 1, Packet(0.0, 0.0, 0.0), 1.0, x1=2.0)      # link lost at 2 deg
    assert s.phase == SAFE and s.hold_x == 2.0
    s, outs = steps(p, s, 1, Packet(0.0, 0.0, 0.0), 1.0, x1=2.5, x2=1.0)  # pushed away
    assert outs[0].u == pytest.approx(p.hold_stiffness * (2.0 - 2.5) - p.safe_damping * 1.0)


def test_master_safe_mode_is_local_damping_only():
    p = side_params(load_config(), MASTER)
    s = side_init(p, 0.0, 0.0)
    s, outs = steps(p, s, 1, None, None, x1=1.0, x2=2.0)
    assert outs[0].u == pytest.approx(-p.safe_damping * 2.0)


def test_estimator_gets_the_saturated_command():
    cfg = load_config(overrides=["bilateral.u_max=0.1", "runtime.ramp_s=0", "bilateral.delay_mode=plain"])
    p = side_params(cfg, SLAVE)
    s = side_init(p, 0.0, 0.0)
    s, outs = steps(p, s, 1, Packet(5.0, 0.0, 0.0), 0.001)
    assert outs[0].u_raw > 1.0 and outs[0].u == pytest.approx(0.1)


def test_timeout_counts_beyond_the_injected_delay():
    cfg = load_config(overrides=["link.m2s.delay_ms=40", "link.m2s.jitter_ms=5"])
    assert link_timeout_s(cfg, SLAVE) == pytest.approx(0.095)
    assert link_timeout_s(cfg, MASTER) == pytest.approx(0.050)


def _skipping_run(kind, skips, catch):
    """A master on the simulated plant, the operator pushing, whose loop misses `skips[n]`
    deadlines before tick n (the plant goes on under the last command meanwhile)."""
    from common.control import side as sd
    from sim.batch.actuator import SimActuator
    cfg = load_config(None, [f"estimator.kind={kind}"])
    p = sd.side_params(cfg, MASTER)
    act = SimActuator(cfg, "master")
    act.enable()
    act.start_experiment()
    fb = act.read()
    s = sd.side_init(p, fb.position, fb.velocity)
    err = []
    for n in range(7000):
        missed = skips.get(n, 0)
        if missed:
            act.skipped(missed)
        fb = act.read()
        s, o = sd.side_step(p, s, fb.position, fb.velocity, None, None, missed if catch else 0)
        err.append(abs(o.est.u_f - act.truth()["f_ext"]))
        act.command(o.u)
    return np.array(err)


@pytest.mark.parametrize("kind", ["asmado", "dob"])
def test_missed_deadlines_are_caught_up_by_the_estimator(kind):
    skips = {4500: 5, 6000: 20}
    ref = _skipping_run(kind, {}, True)
    caught = _skipping_run(kind, skips, True)
    blind = _skipping_run(kind, skips, False)
    for k in skips:
        w = slice(k, k + 50)
        # with the catch-up the force estimate after a stall is as good as without any stall
        assert caught[w].max() <= 1.2 * ref[w].max() + 1e-4
        # without it (one period integrated for several) the sliding terms jump; DOB's slow
        # filter barely notices a short stall
        if kind == "asmado" or skips[k] >= 20:
            assert blind[w].max() > 2.5 * caught[w].max()
    assert np.array_equal(_skipping_run(kind, {}, False), ref)    # no stall: no difference


def test_a_peer_restart_goes_safe_holding_here_and_ramps_in_again():
    from common.control.side import peer_restarted
    cfg = load_config(overrides=["runtime.ramp_s=0.01", "bilateral.delay_mode=tdpa"])
    p = side_params(cfg, SLAVE)
    s = side_init(p, 0.0, 0.0)
    s, _ = steps(p, s, 20, Packet(1.0, 0.0, 0.5), 0.001, x1=0.5, x2=1.0)
    assert s.phase == COUPLED
    r = peer_restarted(p, s, 0.7)
    assert r.phase == SAFE and r.gain == 0.0 and r.hold_x == 0.7
    assert s.coupling != (0.0, 0.0, 0.0)                # the old peer's force did work here
    assert r.coupling == (0.0, 0.0, 0.0)      # tdpa's energies: nothing of the old peer's
    assert r.est == s.est                                # the side's own observer goes on
    s2, outs = steps(p, r, 1, Packet(1.0, 0.0, 0.5), 0.001, x1=0.7)
    assert s2.phase == RAMP and outs[0].event == 4
    # already safe (the peer died first): it keeps holding where the link was lost
    lost, _ = steps(p, s, 1, Packet(1.0, 0.0, 0.5), 1.0, x1=0.5)
    assert peer_restarted(p, lost, 0.9).hold_x == lost.hold_x == 0.5
