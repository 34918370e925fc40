"""The crate's side step (common/core/src/side.rs, coupling.rs, master.rs, slave.rs) against the
Python oracle of it (tests/oracles/side.py: every estimator, delay mode and state estimate, a
coupled arm's modelled load).

Both are fed the same ticks: measurements, remote packets fresh, stale and absent, missed
deadlines (the estimator's catch-up), a restart of the peer; every output field and the state
agree within 4 ulps of the compared vector's largest magnitude (the arithmetic is the same IEEE
operations in the same order; pow in ASMADO's (6) and (8) may differ by an ulp between libm
and numpy, tests/test_core_estimators.py). A whole run of ticks stays within 1e-9.
"""

import numpy as np
import pytest

from common.config import ESTIMATOR_KINDS, load_config, with_overrides
from common.control import side as sd
from common.control.arm import stepper
from common.packet import Packet
from oracles import side as oracle
from master_side.role import MASTER
from slave_side.role import SLAVE
from sim.batch.arm import arm_overrides

pytestmark = pytest.mark.pure

PLAIN = ["bilateral.delay_mode=plain", "runtime.ramp_s=0.02"]
MODES = ("plain", "tdpa", "wave", "predict", "filtered_tdpa", "matched")


def ulps_apart(a, b) -> float:
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    assert a.shape == b.shape
    if a.size == 0:
        return 0.0
    scale = np.spacing(max(np.max(np.abs(a)), np.max(np.abs(b)), 1e-300))
    return float(np.max(np.abs(a - b)) / scale)


def ticks(rng, steps, joints):
    """(x1, x2, remote, age, missed, restart) per tick: a link that comes, goes stale, drops
    packets and a loop that misses deadlines."""
    shape = (joints,) if joints > 1 else ()
    val = (lambda s: rng.normal(0, s, shape)) if joints > 1 else (lambda s: float(rng.normal(0, s)))
    out = []
    echo, energy = -1.0, 0.0
    for n in range(steps):
        # the mode's values as a peer sends them: its counter, the echo of ours (a delay that
        # changes), its cumulative energy
        if n > 8:
            echo = max(echo, float(n - rng.choice([1, 2, 5, 40])))
        energy += float(rng.uniform(0.0, 2e-3))
        remote = None if n < 5 else Packet(val(1.0), val(5.0), val(0.5), float(n - 3), echo, energy)
        age = None if remote is None else float(rng.choice([0.0, 0.001, 0.003, 0.5] if n % 97 > 60
                                                             else [0.0, 0.001]))
        missed = int(rng.choice([0, 0, 0, 0, 1, 3, 150]))
        out.append((val(1.0), val(5.0), remote, age, missed, n == 250))
    return out


def compare(cfg, role, steps=400, seed=0, catch_up=True):
    p = sd.side_params(cfg, role)
    assert p.core is not None
    rng = np.random.default_rng(seed)
    x0 = ticks(rng, 1, cfg.joints)[0]
    s, r = sd.side_init(p, x0[0], x0[1]), oracle.side_init(p, x0[0], x0[1])
    worst = 0.0
    phases = set()
    for x1, x2, remote, age, missed, restart in ticks(rng, steps, cfg.joints):
        missed = missed if catch_up else 0
        if restart:
            s, r = sd.peer_restarted(p, s, x1), oracle.peer_restarted(p, r, x1)
        s, o = sd.side_step(p, s, x1, x2, remote, age, missed)
        r, w = oracle.side_step(p, r, x1, x2, remote, age, missed)
        assert (s.phase, s.gain, o.event) == (int(r.phase), r.gain, int(w.event))
        phases.add(s.phase)
        for a, b in ((o.u, w.u), (o.u_raw, w.u_raw), (o.packet, w.packet), (o.est, w.est),
                     (o.diag, w.diag), (s.est, r.est), (s.hold_x, r.hold_x), (s.last, r.last),
                     (s.obs, r.obs)):
            if cfg.joints == 1:
                assert all(type(v) is float for v in np.ravel(a).tolist())
            if cfg.joints > 1:     # the oracle keeps a value equal for all joints one scalar
                a, b = ([np.broadcast_to(v, (cfg.joints,)) for v in x] if isinstance(x, tuple)
                        else x for x in (a, b))
            worst = max(worst, ulps_apart(a, b))
    assert phases == {sd.WAITING, sd.RAMP, sd.COUPLED, sd.SAFE}
    return worst


@pytest.mark.parametrize("kind", ESTIMATOR_KINDS)
@pytest.mark.parametrize("role", [MASTER, SLAVE], ids=["master", "slave"])
def test_one_joint_is_the_oracles(kind, role):
    cfg = with_overrides(load_config(), PLAIN + [f"estimator.kind={kind}"])
    assert compare(cfg, role) <= 4.0


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("role", [MASTER, SLAVE], ids=["master", "slave"])
def test_every_delay_mode_is_the_oracles(mode, role):
    cfg = with_overrides(load_config(), PLAIN + [f"bilateral.delay_mode={mode}",
                                                 "bilateral.assumed_delay_ms=3"])
    assert compare(cfg, role, seed=MODES.index(mode)) <= 4.0


@pytest.mark.parametrize("mode", ["plain", "wave", "matched"])
@pytest.mark.parametrize("role", [MASTER, SLAVE], ids=["master", "slave"])
def test_an_arm_over_arrays_is_the_oracles(mode, role):
    cfg = with_overrides(load_config(), PLAIN + arm_overrides(8) + ["measurement.mode=realistic",
                                                                    f"bilateral.delay_mode={mode}"])
    assert compare(cfg, role, steps=300, seed=3) <= 4.0


def test_an_arm_of_joint_floats_steps_each_joint_in_the_crate():
    cfg = with_overrides(load_config(), PLAIN + arm_overrides(3))
    st = stepper(cfg, MASTER)
    assert st.kind == "joint floats" and all(p.core is not None for p in st.params)


@pytest.mark.parametrize("estimate", ["luenberger", "levant"])
@pytest.mark.parametrize("feeds", ["all", "estimators"])
@pytest.mark.parametrize("joints", [1, 8])
def test_every_state_estimate_is_the_oracles(estimate, feeds, joints):
    cfg = with_overrides(load_config(), PLAIN + ["measurement.mode=realistic",
                                                 f"measurement.state_estimate={estimate}",
                                                 f"measurement.estimate_feeds={feeds}"]
                         + (arm_overrides(joints) if joints > 1 else []))
    for role in (MASTER, SLAVE):
        assert compare(cfg, role, steps=300, seed=joints) <= 4.0


@pytest.mark.parametrize("model", ["gravity", "dynamics"])
def test_a_coupled_arms_load_is_an_input_of_the_crates_step(model):
    """The load Pinocchio computes before the step (`side_load`) is used where the oracle
    uses it: on ticks without missed deadlines within 4 ulps."""
    from sim.batch.coupled_arm import ARM7_URDF
    cfg = with_overrides(load_config(), PLAIN + arm_overrides(7) + [f"arm.urdf={ARM7_URDF}",
                                                                    f"arm.load_model={model}"])
    assert sd.side_params(cfg, MASTER).core is not None
    for role in (MASTER, SLAVE):
        assert compare(cfg, role, steps=150, seed=7, catch_up=False) <= 4.0


def test_a_coupled_arms_catch_up_interpolates_its_load():
    """Over missed deadlines the crate interpolates the load between the previous sample's and
    this one's where the oracle evaluates the model at each interpolated point. On an arm
    moving as a hand moves it (20° at 1 Hz, 125 °/s), a tick over 1–10 missed deadlines sends a
    force value (u_f) within 2e-3 of its largest of the oracle's (6e-4 measured at 10 missed):
    what the curvature of gravity over the interpolated motion gives. Each such tick is taken off the compared line, from
    the same state, because the chaotic estimators let any difference grow after it."""
    from sim.batch.coupled_arm import ARM7_URDF
    cfg = with_overrides(load_config(), PLAIN + arm_overrides(7) + [f"arm.urdf={ARM7_URDF}",
                                                                    "arm.load_model=gravity"])
    p = sd.side_params(cfg, SLAVE)
    dt, ph = p.dt, np.linspace(0.0, 2.0, 7)
    x = lambda t: (20.0 * np.sin(2 * np.pi * t + ph), 40 * np.pi * np.cos(2 * np.pi * t + ph))
    s, r = sd.side_init(p, *x(0.0), phase=sd.COUPLED), oracle.side_init(p, *x(0.0), phase=sd.COUPLED)
    remote = Packet(*x(0.0), np.zeros(7))
    rel = []
    for n in range(1, 200):
        if n % 10 == 0:
            m = (1, 3, 10)[n // 10 % 3]
            _, o = sd.side_step(p, s, *x((n + m) * dt), remote, 0.0, m)
            _, w = oracle.side_step(p, r, *x((n + m) * dt), remote, 0.0, m)
            rel.append(np.max(np.abs(o.packet.u_f - w.packet.u_f)) / np.max(np.abs(w.packet.u_f)))
        s, _ = sd.side_step(p, s, *x(n * dt), remote, 0.0)
        r, _ = oracle.side_step(p, r, *x(n * dt), remote, 0.0)
    assert 0.0 < max(rel) <= 2e-3, rel


def test_the_role_halves_saturation_and_stop_hold_are_the_oracles():
    """The crate's pieces of the law reached outside a side's step (`common.control.law.half`,
    `saturate`, `common.control.stop_hold.hold_command`: master.rs, slave.rs, side.rs) against
    the oracle's lines (tests/oracles/roles.py), on floats and on arrays: within 4 ulps of the
    largest magnitude (the same few IEEE operations; a wrong sign or gain is off by far more)."""
    from common.control.law import LawParams, half, saturate
    from common.control.stop_hold import HoldParams, hold_command
    from oracles import roles

    rng = np.random.default_rng(11)
    lp = LawParams(kp=2.0, kd=0.05, force_coeff=1.3, u_max=0.8)
    for shape in ((), (7,)):
        v = (lambda: float(rng.normal(0, 3))) if shape == () else (lambda: rng.normal(0, 3, shape))
        for _ in range(50):
            x1, x2, x1r, x2r, ufr, gain = v(), v(), v(), v(), v(), float(rng.uniform(0, 1))
            for role, ref in (("master", roles.master_command), ("slave", roles.slave_command)):
                got = half(role, lp, x1, x2, x1r, x2r, ufr, gain)
                assert type(got) is type(x1)
                assert ulps_apart(got, ref(lp, x1, x2, x1r, x2r, ufr, gain)) <= 4.0
                assert ulps_apart(saturate(got, lp.u_max), roles.saturate(got, lp.u_max)) <= 4.0
            hp = HoldParams(x1r, 1.5, 0.2, 0.8, 10, 1.0)
            want = roles.saturate(roles.slave_safe(_Safe(1.5, 0.2), x1, x2, x1r), 0.8)
            assert ulps_apart(hold_command(hp, x1, x2), want) <= 4.0


class _Safe:
    def __init__(self, hold_stiffness, safe_damping):
        self.hold_stiffness, self.safe_damping = hold_stiffness, safe_damping
