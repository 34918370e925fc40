"""An arm of N joints per side: the per-joint configuration, the simulator's joints against
single-joint runs, the wire's N-joint message, and a two-process arm read back from its logs."""

import json
import math
import subprocess
import time

import numpy as np
import pytest

from common.config import ConfigError, joint_configs, load_config, to_toml
from common.control import side as sd
from common.log.mcaplog import read_log
from common.packet import Packet
from master_side.role import MASTER
from sim.batch.arm import arm_overrides, reference_joints
from sim.batch.experiment import run, run_batch
from transport import wire
from transport.wire import Decoder, Message, encode, session_id

import realtime_runs as rr
from conftest import teleop_cmd

pytestmark = pytest.mark.system

KEY = bytes(range(32))


# -- configuration ------------------------------------------------------------------------------

def test_joints_inherit_the_shared_settings_and_override_their_own(tmp_path):
    f = tmp_path / "arm.toml"
    f.write_text('joints = 3\n[plant]\nmass = 0.004\n[bilateral]\nkp = 2.5\n'
                 '[[joint]]\nplant.mass = 0.003\ncan.motor_id = 4\n'
                 '[[joint]]\nenv.wall_position = 2.0\noperator.scale = 0.8\n')
    cfg = load_config(f)
    js = joint_configs(cfg)
    assert [j.plant.mass for j in js] == [0.003, 0.004, 0.004]
    assert [j.can.motor_id for j in js] == [4, 1, 1]
    assert [j.env.wall_position for j in js] == [3.0, 2.0, 3.0]
    assert [j.operator.scale for j in js] == [1.0, 0.8, 1.0]
    assert all(j.bilateral.kp == 2.5 and j.joints == 1 and not j.joint for j in js)
    # what `teleop config` prints reads back as the same arm
    again = tmp_path / "again.toml"
    again.write_text(to_toml(cfg))
    assert joint_configs(load_config(again)) == js


@pytest.mark.parametrize("sets, words", [
    (["joints=2", "joint=[{}, {plant.mass=-1}]"], ["joint[1].plant.mass", "-1"]),
    (["joints=2", "joint=[{plant.mas=1}]"], ["'mas'", "joint[0].plant"]),
    (["joints=2", "joint=[{estimator.kind=\"dob\"}]"], ["joint[0].estimator.kind", "shared"]),
    (["joints=2", "joint=[{link.seed=3}]"], ["joint[0].link.seed", "not a per-joint key"]),
    (["joints=1", "joint=[{}, {}]"], ["'joint'", "2 entries", "joints = 1"]),
    (["joints=0"], ["'joints'", "0"]),
    (["joints=2", "joint=[{can.direction=0}]"], ["joint[0]", "can.direction"]),
])
def test_bad_joint_entries_name_the_joint_and_key(sets, words):
    with pytest.raises(ConfigError) as e:
        load_config(None, sets)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_a_bad_joint_entry_is_a_one_line_exit_2():
    r = subprocess.run([*teleop_cmd(), "sim", "--set", "joints=2", "--set", "joint=[{plant.mass=0}]"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "joint[0].plant.mass" in r.stderr and "Traceback" not in r.stderr


def test_one_joint_is_the_single_joint_side():
    cfg = load_config()
    assert joint_configs(cfg) == [cfg]
    p = sd.side_params(cfg, MASTER)
    assert isinstance(p.u_max, float) and p.joints == 1 and p.load is None


def test_an_arm_side_stacks_only_what_differs():
    cfg = load_config(None, ["joints=3", "joint=[{bilateral.kp=3.0}, {}, {nominal.mass=0.003}]"])
    p = sd.side_params(cfg, MASTER)
    assert np.array_equal(p.cp.law.kp, [3.0, 2.0, 2.0])
    assert isinstance(p.cp.law.kd, float)            # the same for all joints: one scalar
    assert np.array_equal(p.ep.mass, [0.0025, 0.0025, 0.003])


# -- the simulator: each joint of an arm is the single-joint run of its parameters ---------------

def test_each_joint_of_an_arm_is_the_single_joint_run_of_its_parameters():
    arm = load_config(None, ["sim.duration_s=8", "joints=3",
                             "joint=[{}, {operator={scale=0.8, phase_s=0.5}, env.wall_position=2.4},"
                             " {operator.phase_s=1.0, plant.mass=0.003, bilateral.kp=3.0}]"])
    res = run(arm)
    assert len(res.joints) == 3 and res.joint_metrics == res.joints
    singles = run_batch(joint_configs(arm))
    for k, single in enumerate(singles):
        a, b = res.joints[k], single.metrics
        assert b["max_sync_error_deg"] > 1e-3          # the joint met its wall
        for m, v in b.items():
            if isinstance(v, float):
                # the same equations, over arrays of the arm instead of floats of one joint:
                # equal to rounding (a vectorised sin may differ from math.sin in the last bit)
                assert a[m] == pytest.approx(v, rel=1e-9, abs=1e-12), (k, m)
            else:
                assert a[m] == v
    # the joints differ: their own profiles and walls
    assert len({round(j["max_sync_error_deg"], 9) for j in res.joints}) == 3


def test_the_reference_arm_drives_every_joint_differently():
    js = reference_joints(4)
    assert [j["operator"]["phase_s"] for j in js] == [0.0, 0.25, 0.5, 0.75]
    assert all(j["env"]["wall_position"] < 3.0 for j in js[1:])
    assert arm_overrides(1) == []


# -- the wire -------------------------------------------------------------------------------------

def arm_msg(n, seq=1, role="master"):
    rng = np.random.default_rng(n)
    pk = Packet(*rng.normal(size=(6, n)))
    return Message(role, session_id("arm"), seq, 123, 4, 5, 6, pk, 0x3, 77, 9)


@pytest.mark.parametrize("n", [1, 2, 7, 8, 256])
def test_a_message_carries_every_joint_and_reads_back(n):
    m = arm_msg(n)
    data = encode(m, KEY)
    assert len(data) == wire.size(n) == 88 + 48 * n
    assert data[7] == n - 1                          # the joint count, in the header
    got = Decoder("arm", "master", KEY, joints=n).decode(data)
    assert got is not None
    for a, b in zip(got.packet, m.packet):
        assert np.array_equal(np.asarray(a, dtype=float).ravel(), np.asarray(b).ravel())
    assert got._replace(packet=None) == m._replace(packet=None)


def test_one_joint_is_the_version_2_message_byte_for_byte():
    m = arm_msg(1)
    floats = m._replace(packet=Packet(*(float(v[0]) for v in m.packet)))
    assert encode(m, KEY) == encode(floats, KEY)
    assert len(encode(floats, KEY)) == wire.SIZE == 136


def test_a_peer_with_another_joint_count_is_a_counted_rejection():
    d = Decoder("arm", "master", KEY, joints=8)
    assert d.decode(encode(arm_msg(7), KEY)) is None
    assert d.decode(encode(arm_msg(1), KEY)) is None
    assert d.rejections["joints"] == 2 and d.peer_joints == 1 and d.accepted == 0
    assert d.decode(encode(arm_msg(8, seq=2), KEY)) is not None


def test_the_joint_count_is_authenticated():
    data = bytearray(encode(arm_msg(2), KEY))
    data[7] = 0        # claims one joint: the size says otherwise, and the MAC covers the byte
    d = Decoder("arm", "master", KEY, joints=2)
    assert d.decode(bytes(data)) is None and d.rejections["mac"] == 1


def test_plausibility_checks_every_joint():
    n = 4
    pk = Packet(np.zeros(n), np.array([0.0, 0.0, 5e4, 0.0]), np.zeros(n), 0.0, 0.0, 0.0)
    m = Message("master", session_id("arm"), 1, 123, 0, 0, 0, pk, 0, 77, 0)
    d = Decoder("arm", "master", KEY, wire.Limits(max_speed=1e3), joints=n)
    assert d.decode(encode(m, KEY)) is None and d.rejections["speed"] == 1


# -- two processes ----------------------------------------------------------------------------------

def test_two_processes_drive_an_arm_and_log_every_joint(tmp_path):
    duration = 7
    r = subprocess.run([*teleop_cmd(), "demo", "--json", "--joints", "2", "--duration", str(duration),
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=duration + 180)
    assert r.returncode == 0, r.stderr[-2000:]
    d = json.loads(r.stdout)
    assert d["joints"] == 2 and len(d["per_joint"]) == 2
    # each side's CPU in steady state, as the one-joint demo gives it
    assert all(0.0 < d["cpu"][r] < 2.0 for r in ("master", "slave")), d.get("cpu")
    for j in d["per_joint"]:
        two, inp = j["two_process"], j["in_process"]
        assert two["stable"] and inp["stable"]
        assert two["max_sync_error_deg"] > 0 and inp["max_sync_error_deg"] > 0
        assert all(math.isfinite(v) for v in j["ratio"].values() if v is not None)
    # the joints are driven apart: joint 1's operator starts later and pushes less
    m = read_log(d["files"]["master_log"])
    a = m.arrays("/master/tick")
    assert a["x1"].shape[1] == 2 and a["u_f"].shape[1] == 2
    live = np.isfinite(a["x_h"]).all(axis=1) & (a["t_s"] > 5.0)
    assert np.all(a["x_h"][live, 1] < a["x_h"][live, 0] + 1e-9)
    assert np.array_equal(m.arrays("/master/tick", 1)["x1"], a["x1"][:, 1])
    # the tick channel's schema says array for a joint's field (what Foxglove plots by index)
    from mcap.reader import make_reader
    with open(d["files"]["master_log"], "rb") as f:
        schemas = {s.name: json.loads(s.data) for s in make_reader(f).get_summary().schemas.values()}
    props = schemas["teleop.Tick2"]["properties"]
    assert props["x1"]["type"] == "array" and props["x1"]["items"] == {"type": "number"}
    assert props["phase"]["type"] == "integer" and "items" not in props["phase"]
    r = subprocess.run([*teleop_cmd(), "log", "info", "--json", d["files"]["slave_log"]],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert [j["joint"] for j in info["ticks"]["joints"]] == [0, 1]
    assert all(j["x1_deg"]["max"] > 1.0 for j in info["ticks"]["joints"])


EIGHT_S = 9          # the last joint's operator starts at 5.75 s


def _ratio(j):
    return j["ratio_measured_link"]["max_sync_error_deg"]


def _out_of_band(d):
    return [j["joint"] for j in d["per_joint"] if _ratio(j) is None or abs(_ratio(j) - 1.0) > 0.25]


def _stalled_at(d):
    return [j["joint"] for j in d["per_joint"] if sum(j["max_sync_error_at"]["missed_deadlines"].values())]


@pytest.fixture(scope="module")
def eight_joints(tmp_path_factory):
    """The arm of the issue's demo: eight joints a side (the step over numpy arrays), run once
    under `make test`, and under `make realtime` until each joint's max sync error is within 25 %
    of the in-process simulator's at the link the pair measured (`sim.logs.metrics.measured_link`:
    one packet two samples late at a contact moves a max by 20 % here). A run is judged if its
    host kept up with it, and unless every joint out of the band was above it and had a loop
    miss a deadline just before its max (a stall the simulator does not replay; it only makes a
    max larger). The chosen run and every attempt."""
    tmp_path = tmp_path_factory.mktemp("eight-joints")

    def run(i):
        r = subprocess.run([*teleop_cmd(), "demo", "--json", "--joints", "8", "--duration",
                            str(EIGHT_S), "--out", str(tmp_path / f"try{i}")],
                           capture_output=True, text=True, timeout=EIGHT_S + 240)
        assert r.returncode == 0, r.stderr[-2000:]
        return json.loads(r.stdout)

    def kept_up(d):
        # a stall only makes a max larger: it excuses a joint above the band, none below it
        bad = _out_of_band(d)
        above = [j["joint"] for j in d["per_joint"] if j["joint"] in bad and (_ratio(j) or 0) > 1.25]
        return rr.summary_kept_up(d) and not (bad and bad == above and set(bad) <= set(_stalled_at(d)))

    def figures(d):
        return {"max_sync_ratio": [_ratio(j) and round(_ratio(j), 3) for j in d["per_joint"]],
                "at_constant_delay": [round(j["ratio"]["max_sync_error_deg"], 3) for j in d["per_joint"]],
                "measured_link_error": d.get("measured_link_error"),
                "stall_at_max_of_joints": _stalled_at(d),
                "overruns": {r: lp["overruns"] for r, lp in d["loop"].items()},
                "link_lost": d["link"]["link_lost_events"]}

    tried = rr.attempts(run, lambda d: not _out_of_band(d), kept_up, figures,
                        deadlines=EIGHT_S * 1000, n=3)
    return rr.completed(tried, "eight-joint demo").result, tried


def test_two_processes_drive_eight_joints_stable_over_the_whole_run(eight_joints):
    d, _ = eight_joints
    assert d["joints"] == 8 and len(d["per_joint"]) == 8
    for j in d["per_joint"]:
        assert j["two_process"]["stable"] and j["in_process"]["stable"], j
        # the simulator at a link a stalled host held up for tens of ms is not the case
        assert j["in_process_measured_link"]["stable"] or not rr.summary_kept_up(d), j
        assert j["in_process"]["max_sync_error_deg"] > 0.0
    # experiment time is wall time: the ticks run plus the deadlines missed cover the run (a
    # stalled host ticks fewer, judged or not)
    assert all(lp["ticks"] + lp["overruns"] >= EIGHT_S * 900 for lp in d["loop"].values()), d["loop"]


@pytest.mark.realtime
def test_two_processes_drive_eight_joints_as_the_simulator_does(eight_joints):
    rr.judge(eight_joints[1], "eight-joint demo within 25 % of the simulator, per joint")


def test_a_peer_with_another_joint_count_stops_both_sides_with_one_line(tmp_path):
    import os
    from transport.auth import KEY_ENV, new_key_text
    from transport.ports import free_port
    port = free_port()
    env = dict(os.environ, **{KEY_ENV: new_key_text().strip()})
    sets = ["link.session=arm-mismatch", "runtime.wait_for_peer_s=30", "runtime.rt_priority=0"]
    procs = {}
    for role, where, n in (("master", "listen", 2), ("slave", "connect", 1)):
        procs[role] = subprocess.Popen(
            [*teleop_cmd(), role, *sum((["--set", s] for s in
                                        [*sets, f"joints={n}", f'zenoh.{where}=["tcp/127.0.0.1:{port}"]']), []),
             "--log", str(tmp_path / f"{role}.mcap")], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True)
    try:
        for role, p in procs.items():
            _, err = p.communicate(timeout=25)      # well before runtime.wait_for_peer_s
            assert p.returncode == 2, err[-1000:]
            lines = [ln for ln in err.strip().splitlines() if "joints" in ln]
            assert len(lines) == 1 and "Traceback" not in err, err[-1000:]
            theirs, mine = (1, 2) if role == "master" else (2, 1)
            assert f"sends {theirs} joints, this side has {mine}" in lines[0], lines[0]
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()


def test_one_joints_fault_stops_every_joint_of_the_arm():
    """Two MIT joints, each on its own (virtual) bus with its own simulated drive, opened by
    name as one `CanArm`; a fault of joint 1's drive is a safe stop of the whole arm: both
    drives disabled."""
    import uuid


    from common.actuator import open_actuator
    from common.errors import ActuatorError
    from common.motors.protocols.mit.arm import CanArm
    from sim.drives.host import drive_class
    SimMitMotor = drive_class("mit")

    chans = [f"arm-{uuid.uuid4().hex[:8]}" for _ in range(2)]
    cfg = load_config(None, ["actuator.kind=\"mit\"", "joints=2", "can.max_missed_replies=5",
                             f'joint=[{{can.channel="{chans[0]}", can.motor_id=1}}, '
                             f'{{can.channel="{chans[1]}", can.motor_id=2}}]'])
    sims = [SimMitMotor(j).start() for j in joint_configs(cfg)]
    arm = open_actuator("mit", cfg, "slave")
    try:
        assert isinstance(arm, CanArm) and arm.n == 2 and len(arm.buses) == 2
        arm.enable()
        assert all(s.enabled for s in sims)
        for _ in range(20):
            fb = arm.read()
            arm.command(np.array([0.3, 0.3]))
            time.sleep(0.001)
        assert fb.position.shape == (2,) and not fb.fault
        sims[1].inject("no_reply")
        err = None
        for _ in range(3000):
            try:
                arm.read()
                arm.command(np.array([0.3, 0.3]))
            except ActuatorError as e:
                err = str(e)
                break
            time.sleep(0.001)
        assert err is not None and err.startswith("joint 1 ") and "missed in a row" in err, err
        deadline = time.monotonic() + 2.0
        while any(s.enabled for s in sims) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not any(s.enabled for s in sims)       # joint 0 stopped with joint 1
    finally:
        arm.close()
        for s in sims:
            s.stop()


@pytest.mark.parametrize("role_name", ["master", "slave"])
def test_the_step_joint_by_joint_on_floats_is_the_step_over_arrays(role_name):
    """The processes' two paths for an arm (`common.control.arm`): a float step per joint
    gathered into arrays, and the step over numpy arrays, through ramp-in, link losses and the
    delay mode's state, give the same numbers."""
    from common.control.arm import arm_init, arm_params, arm_step, stepper
    from slave_side.role import SLAVE
    role = MASTER if role_name == "master" else SLAVE
    n = 3
    cfg = load_config(None, arm_overrides(n) + ["joint=[{bilateral.kp=3.0}, {nominal.mass=0.003}]"])
    assert stepper(cfg, role).kind == "joint floats"
    assert stepper(load_config(None, arm_overrides(4)), role).kind == "numpy"
    assert stepper(load_config(None, arm_overrides(8)), role).kind == "numpy"
    assert stepper(load_config(), role).kind == "floats"
    pa, pf = sd.side_params(cfg, role), arm_params(cfg, role)
    x = np.zeros(n)
    sa, sf = sd.side_init(pa, x, x), arm_init(pf, x, x)
    rng = np.random.default_rng(1)
    w = np.arange(1, n + 1) * 1e-3
    phases = set()
    for i in range(1500):
        x1, x2 = np.sin(i * w), np.cos(i * w)
        rp = None
        if i > 5 and i % 300 > 80:                       # silent spells: safe mode, ramp back
            rp = Packet(*(rng.normal(size=n) * 0.1 for _ in range(3)), np.full(n, float(i)),
                        np.full(n, float(i - 3)), np.zeros(n))
        age = 0.001 if rp is not None else None
        sa, oa = sd.side_step(pa, sa, x1, x2, rp, age, i % 7 == 0 and 2 or 0)
        sf, of = arm_step(pf, sf, x1, x2, rp, age, i % 7 == 0 and 2 or 0)
        assert oa.event == of.event and sa.phase == sf.phase and sa.gain == sf.gain
        for a, b in ((oa.u, of.u), (oa.u_raw, of.u_raw), (oa.est.u_f, of.est.u_f),
                     *zip(oa.packet, of.packet)):
            np.testing.assert_allclose(np.broadcast_to(a, (n,)), b, rtol=1e-12, atol=1e-12)
        phases.add(int(sa.phase))
    assert phases == {sd.WAITING, sd.RAMP, sd.COUPLED, sd.SAFE}
