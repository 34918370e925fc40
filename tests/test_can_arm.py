"""CAN for an arm: the bus-load model against hand-computed frames, and `CanArm` driving N
simulated MIT drives served by one `SimBus` per bus, over python-can's virtual bus (CAN FD
and classic). A spy bus on each channel records what went out."""

from __future__ import annotations

import dataclasses
import os
import random
import re
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from common.config import CanConfig
from common.errors import ActuatorError, ConfigError
from common.motors import protocols
from common.motors import busload as bl
from common.motors.protocols.mit import codec as mit
from common.motors.protocols.mit.arm import CanArm, check_bus_load, group_joints
from common.motors.protocols.mit.driver import MitMotor
from sim.drives.host import SimBus

from conftest_can import can_cfg, drain, run_for

# what the MIT protocol says one joint puts on its bus per tick: command and reply, 8 bytes each
MIT_FRAMES = protocols.get("mit").joint_frames(CanConfig())

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]
ROOT = Path(__file__).resolve().parents[1]
MBIT = 1_000_000


# -- the bit-count model ---------------------------------------------------------------------

def test_classic_frame_bits_by_hand():
    # SOF 1, id 11, RTR 1, IDE 1, r0 1, DLC 4, data 64, CRC 15, CRC delim 1, ACK 2, EOF 7, IFS 3
    assert bl.frame_bits(bl.FrameSpec(8), fd=False) == (111, 0)
    # worst stuffing: one bit per 4 after the first of SOF .. CRC (34 + 64 = 98 bits) -> 24
    assert bl.frame_bits(bl.FrameSpec(8), fd=False, stuffing="worst") == (135, 0)
    assert bl.frame_bits(bl.FrameSpec(6), fd=False) == (95, 0)
    # 29-bit id: + SRR 1 + 18 id bits + r1 1
    assert bl.frame_bits(bl.FrameSpec(8, extended_id=True), fd=False) == (131, 0)
    assert bl.frame_bits(bl.FrameSpec(8, remote=True), fd=False) == (47, 0)


def test_fd_frame_bits_by_hand():
    # nominal: SOF, id 11, RRS, IDE, FDF, res, BRS = 17; CRC delim, ACK 2, EOF 7, IFS 3 = 13
    # data rate: ESI 1, DLC 4, 64, stuff count 4, CRC 17, fixed stuff bits ceil(21/4) = 6
    assert bl.frame_bits(bl.FrameSpec(8), fd=True) == (30, 96)
    # 9 bytes are padded to 12; above 16 bytes CRC 21 (+1 fixed stuff bit)
    assert bl.frame_bits(bl.FrameSpec(9), fd=True) == (30, 1 + 4 + 96 + 4 + 17 + 6)
    assert bl.frame_bits(bl.FrameSpec(20), fd=True) == (30, 1 + 4 + 160 + 4 + 21 + 7)
    with pytest.raises(ValueError):
        bl.fd_length(65)


def test_mit_joints_per_bus_at_1khz():
    classic = bl.BusTiming(MBIT)
    fd = bl.BusTiming(MBIT, fd=True, data_bitrate=5 * MBIT)
    # one MIT joint per tick: command + reply = 2 x 111 bits = 222 us at 1 Mbit/s
    assert bl.load([MIT_FRAMES], classic, 1000) == pytest.approx(0.222)
    # FD 1/5: 2 x (30 us + 96 / 5 us) = 98.4 us
    assert bl.load([MIT_FRAMES], fd, 1000) == pytest.approx(0.0984)
    assert bl.how_many_fit(MIT_FRAMES, classic, 1000, 0.8) == 3
    assert bl.how_many_fit(MIT_FRAMES, fd, 1000, 0.8) == 8
    # the load is linear in the rate and in the joints
    assert bl.load([MIT_FRAMES] * 4, classic, 500) == pytest.approx(0.444)
    assert bl.how_many_fit(MIT_FRAMES, classic, 1000, 0.8, stuffing="worst") == 2
    # without bit-rate switch an FD frame is all nominal bits: worse than classic
    slow = bl.BusTiming(MBIT, fd=True, brs=False)
    assert bl.load([MIT_FRAMES], slow, 1000) == pytest.approx(0.252)


def test_check_refuses_with_one_line_saying_what_fits():
    plan = bl.BusPlan("can0", bl.BusTiming(MBIT), (MIT_FRAMES,) * 8, fd_capable=True,
                      protocol="MIT")
    with pytest.raises(ConfigError) as e:
        bl.check(plan, 1000)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith("can bus can0: 8 MIT joints at 1000 Hz need 178% of 1 Mbit/s "
                          "classic CAN (limit 80%); 3 fit at 1000 Hz")
    assert "all 8 at 450 Hz or less" in msg          # 0.8 / 1.776 x 1000 Hz
    assert "or use CAN FD 1/5 Mbit/s (79%)" in msg
    # drives that speak classic CAN only are not offered FD
    plan = dataclasses.replace(plan, fd_capable=False)
    with pytest.raises(ConfigError) as e:
        bl.check(plan, 1000)
    assert "CAN FD" not in str(e.value)
    assert bl.check(dataclasses.replace(plan, per_joint=(MIT_FRAMES,) * 3), 1000) \
        == pytest.approx(0.666)


# -- the arm -----------------------------------------------------------------------------------

def joint_cfgs(n: int, first_id: int = 1, **keys):
    """`n` whole configs for drives on one (new) channel, ids first_id.., joint i's direction
    alternating, so the tests see each joint's own sign and scale."""
    base = can_cfg(**keys)
    return [dataclasses.replace(base, can=dataclasses.replace(
        base.can, motor_id=first_id + i, direction=1 if i % 2 == 0 else -1))
        for i in range(n)]


ARM_KEYS = dict(profile="dm-j4310", watchdog_timeout_s=0.5, sim__timeout_s=0.5,
                reply_timeout_s=0.05, collect_timeout_s=0.003)


@pytest.fixture
def rig():
    """rig(cfg lists, one per bus) -> (arm, sims, spies); everything is closed afterwards."""
    arms, sims, spies = [], [], []

    def _make(*per_bus):
        s = [SimBus("mit", cfgs).start() for cfgs in per_bus]
        sims.extend(s)
        b = [can.Bus(interface="virtual", channel=cfgs[0].can.channel) for cfgs in per_bus]
        spies.extend(b)
        arms.append(CanArm([c.can for cfgs in per_bus for c in cfgs], "slave", 0.001))
        return arms[-1], s, b
    yield _make
    for a in arms:
        a.close()
    for s in sims:
        s.stop()
    for b in spies:
        b.shutdown()


def exchange(arm: CanArm, u, ticks: int) -> int:
    """`ticks` rounds of read (collect) and command at about 1 kHz; ticks where every joint's
    reply to the previous command had arrived."""
    complete = 0
    for _ in range(ticks):
        fb = arm.read()
        complete += bool(fb.fresh.all())
        arm.command(u)
        time.sleep(0.0005)
    return complete


@pytest.mark.parametrize("io_mode", ["thread", "poll"])
def test_eight_damiao_joints_on_one_fd_bus(rig, io_mode):
    # read() waits for every reply (however loaded the machine): the batches are counted exactly
    cfgs = joint_cfgs(8, fd=True, io_mode=io_mode, **dict(ARM_KEYS, collect_timeout_s=0.5))
    arm, (sim,), (spy,) = rig(cfgs)
    assert arm.bus_load[cfgs[0].can.channel] == pytest.approx(8 * 0.0984)
    arm.enable()
    x0 = arm.read().position.copy()
    u = np.linspace(-3.0, 3.0, 8)
    ticks = 150
    complete = exchange(arm, u, ticks)
    arm._collect(0.5)
    fb = arm.read()
    st = arm.status()
    assert not fb.fault and not st["fault"]
    # every joint answered every frame sent to it: 3 enable requests, then one per tick
    assert [j["replies"] for j in st["joints"]] == [3 + ticks] * 8
    assert [m.received for m in sim.motors] == [3 + ticks] * 8
    assert complete == ticks - 1           # the first read answers no command
    # each joint moved its own way and the more, the larger its command
    moved = fb.position - x0
    assert np.all(np.sign(moved) == np.sign(u)), moved
    assert abs(moved[0]) > abs(moved[2]) > abs(moved[3])
    # one cycle time (batch sent -> last reply) per batch
    cyc = st["buses"][f"virtual:{cfgs[0].can.channel}"]["cycle_us"]
    assert cyc["n"] == ticks and cyc["p50_us"] > 0
    arm.close()
    msgs = drain(spy)
    cmds = [m for m in msgs if m.arbitration_id in range(1, 9)]
    replies = [m for m in msgs if m.arbitration_id in range(0x11, 0x19)]
    assert cmds and replies
    assert all(m.is_fd and m.bitrate_switch for m in cmds + replies)
    # the close disabled every joint
    for i in range(1, 9):
        assert any(m.arbitration_id == i and bytes(m.data) == mit.DISABLE for m in cmds)


def test_the_same_eight_joints_on_classic_can_are_refused_before_any_bus_opens():
    cfgs = joint_cfgs(8, fd=False, bitrate=MBIT, **ARM_KEYS)
    spy = can.Bus(interface="virtual", channel=cfgs[0].can.channel)
    try:
        with pytest.raises(ConfigError) as e:
            CanArm([c.can for c in cfgs], "slave", 0.001)
        msg = str(e.value)
        ch = cfgs[0].can.channel
        assert re.fullmatch(rf"can bus {ch}: 8 MIT joints at 1000 Hz need 178% of 1 Mbit/s "
                            r"classic CAN \(limit 80%\); 3 fit at 1000 Hz, .*or use CAN FD "
                            r"1/5 Mbit/s \(79%\).*", msg), msg
        assert drain(spy, 0.02) == []
    finally:
        spy.shutdown()
    # the load check alone, as a side runs it at start-up; a slower loop fits
    with pytest.raises(ConfigError):
        check_bus_load([c.can for c in cfgs], 1000.0)
    assert check_bus_load([c.can for c in cfgs], 400.0)[cfgs[0].can.channel] \
        == pytest.approx(8 * 0.222 * 0.4)


def test_several_buses_per_side(rig):
    fd = joint_cfgs(5, fd=True, **ARM_KEYS)
    classic = joint_cfgs(3, first_id=6, profile="ak80-6",
                         **{k: v for k, v in ARM_KEYS.items() if k != "profile"})
    arm, sims, spies = rig(fd, classic)
    assert len(arm.buses) == 2
    arm.enable()
    u = np.array([1.0, -1.0, 1.0, -1.0, 1.0, 2.0, -2.0, 2.0])
    x0 = arm.read().position.copy()
    exchange(arm, u, 100)
    arm._collect(0.5)
    fb = arm.read()
    assert not fb.fault
    assert np.all(np.sign(fb.position - x0) == np.sign(u))
    arm.close()
    assert all(m.is_fd for m in drain(spies[0]))
    assert not any(m.is_fd for m in drain(spies[1]))


@pytest.mark.parametrize("fault,why", [("over_temperature", r"status 0xB|temperature"),
                                       ("no_reply", r"replies missed in a row"),
                                       ("error", r"status 0xA")])
def test_one_joints_fault_disables_every_joint(rig, fault, why):
    cfgs = joint_cfgs(8, fd=True, io_mode="poll",
                      **dict(ARM_KEYS, reply_timeout_s=0.005, max_missed_replies=5))
    arm, (sim,), (spy,) = rig(cfgs)
    arm.enable()
    exchange(arm, np.zeros(8), 20)
    drain(spy, 0.0)
    sim.motors[5].inject(fault)
    end = time.perf_counter() + 3.0
    err = None
    while time.perf_counter() < end and err is None:
        try:
            arm.read()
            arm.command(np.full(8, 0.5))
        except ActuatorError as e:
            err = str(e)
        time.sleep(0.001)
    assert err is not None, arm.status()
    assert err.startswith("joint 5 'slave5' (dm-j4310 id 0x06"), err
    assert re.search(why, err), err
    assert arm.read().fault == err
    msgs = drain(spy)
    for i in range(1, 9):              # every joint's limp and disable frames went out
        assert any(m.arbitration_id == i and bytes(m.data) == mit.DISABLE for m in msgs), i
    with pytest.raises(ActuatorError):
        arm.command(np.zeros(8))
    assert not any(m.is_enabled() for m in sim.motors[:5] + sim.motors[6:])


def test_bus_config_is_checked():
    fd = joint_cfgs(2, fd=True, profile="ak80-6")
    with pytest.raises(ConfigError, match=r"joint 0: can.fd = true .* 'ak80-6' \(cubemars\) "
                                          r"speaks classic CAN only"):
        group_joints([c.can for c in fd])
    same = joint_cfgs(2)
    dup = [same[0].can, dataclasses.replace(same[1].can, motor_id=1)]
    with pytest.raises(ConfigError, match=r"joint 1: command id 0x001"):
        group_joints(dup)
    # Damiao's reply id of motor 1 (0x11) is motor 0x11's command id
    clash = [same[0].can, dataclasses.replace(same[1].can, motor_id=0x11)]
    with pytest.raises(ConfigError, match=r"joint 1: command id 0x011"):
        group_joints(clash)
    mixed = [same[0].can, dataclasses.replace(same[1].can, bitrate=500_000)]
    with pytest.raises(ConfigError, match=r"joint 1: can.bitrate = 500000 differs"):
        group_joints(mixed)


def test_one_motor_path_is_unchanged_beside_a_bus_of_drives():
    # the single-motor driver against one drive of a SimBus (classic, as before)
    cfgs = joint_cfgs(2, **dict(ARM_KEYS, collect_timeout_s=0.0))
    with SimBus("mit", cfgs).start():
        with MitMotor(cfgs[1], "slave") as motor:
            motor.enable()
            x0 = motor.read().position
            run_for(motor, -2.0, 0.1)            # joint 1 has direction -1: sign flips twice
            fb = motor.read()
            assert not fb.fault and fb.position < x0


def test_eight_joint_arm_across_processes_over_udp_multicast_fd():
    """The drives in another process (`teleop can simulate --motors 8 --fd`), CAN FD frames
    over udp_multicast; udp_multicast echoes one's own frames, which the arm counts as foreign."""
    grp, port = f"239.74.{random.randint(100, 250)}.{random.randint(1, 250)}", \
        random.randint(40000, 59999)
    # every wait and watchdog longer than a stall of either process on a loaded host (the
    # waits end at the replies, so they cost nothing when it is quiet)
    keys = dict(ARM_KEYS, interface="udp_multicast", channel=grp, fd=True,
                bus_options=[f"port={port}"], collect_timeout_s=5.0, enable_timeout_s=5.0,
                watchdog_timeout_s=5.0)
    p = subprocess.Popen(
        ["timeout", "-s", "KILL", "40", sys.executable, "-m", "common.cli.main", "can", "simulate",
         "--interface", "udp_multicast", "--channel", grp, "--bus-option", f"port={port}",
         "--motors", "8", "--fd", "--timeout-s", "5", "--duration-s", "20"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        assert p.stdout.readline().strip() == "ready", p.stderr.read()
        base = can_cfg(**keys)
        cans = [dataclasses.replace(base.can, motor_id=i + 1) for i in range(8)]
        with CanArm(cans, "master", 0.001) as arm:
            arm.enable()
            x0 = arm.read().position.copy()
            u = np.linspace(2.0, -2.0, 8)
            assert exchange(arm, u, 100) == 99
            arm._collect(5.0)
            fb = arm.read()
            assert not fb.fault
            assert np.all(np.sign(fb.position - x0) == np.sign(u))
            assert [j["replies"] for j in arm.status()["joints"]] == [103] * 8
    finally:
        p.terminate()
        out, err = p.communicate(timeout=10)
    m = re.search(r"done received=(\d+) replies=(\d+)", out)
    assert m, (out, err)
    assert int(m.group(1)) >= 8 * 103          # + the disable frames of the close


def test_busload_command_line(capsys):
    assert bl.main(["--joints", "8"]) == 2
    assert capsys.readouterr().out.startswith("can bus can0: 8 MIT joints at 1000 Hz need 178%")
    assert bl.main(["--joints", "8", "--fd"]) == 0
    assert "79% of CAN FD 1/5 Mbit/s" in capsys.readouterr().out
    assert bl.main(["--joints", "3", "--protocol", "odrive", "--rate-hz", "1000"]) == 0
    assert bl.main(["--table"]) == 0
    out = capsys.readouterr().out
    assert "| MIT (Damiao, CubeMars) | CAN FD 1/5 Mbit/s | 9.8% | 8 |" in out


def test_joint_configs_inherit_the_shared_can_section():
    from common.config import joint_configs
    base = can_cfg(fd=True, max_torque_nm=1.5)

    def joints(*entries):
        return [jc.can for jc in joint_configs(dataclasses.replace(
            base, joints=len(entries), joint=[{"can": e} for e in entries]))]
    cans = joints({"motor_id": 1}, {"motor_id": 2, "direction": -1, "profile": "dm-j4340",
                                    "max_torque_nm": 5.0})
    assert [c.motor_id for c in cans] == [1, 2] and cans[1].direction == -1
    assert cans[0].fd and cans[1].fd and cans[0].max_torque_nm == 1.5
    assert cans[0].channel == cans[1].channel == base.can.channel
    with pytest.raises(ConfigError, match=r"unknown config key 'motorid' in \[joint\[1\]\.can\]"):
        joints({}, {"motorid": 3})
    with pytest.raises(ConfigError, match=r"joint\[0\]\.can\.motor_id"):
        joints({"motor_id": 0x800})
    with pytest.raises(ConfigError, match=r"^joint\[0\]: config key 'can.max_torque_nm'"):
        joints({"max_torque_nm": 50.0})


def test_watchdog_and_drive_timeout_act_on_every_joint(rig):
    cfgs = joint_cfgs(4, fd=True, **dict(ARM_KEYS, watchdog_timeout_s=0.05, drive_timeout_ms=40))
    arm, (sim,), (spy,) = rig(cfgs)
    arm.enable()
    # the drive's own TIMEOUT register was written on every joint (50 µs ticks)
    assert [m.registers[mit.DM_RID_TIMEOUT] for m in sim.motors] == [800] * 4
    exchange(arm, np.zeros(4), 10)
    drain(spy, 0.0)
    end = time.perf_counter() + 3.0
    while not arm.read().fault and time.perf_counter() < end:
        time.sleep(0.01)                     # no command(): the host watchdog fires
    assert re.fullmatch(r"arm 'slave' \(4 joints on 1 bus\(es\)\): no command for \d+\.\d+ s "
                        r"\(watchdog_timeout_s 0\.05\)", arm.read().fault)
    msgs = drain(spy)
    for i in range(1, 5):
        assert any(m.arbitration_id == i and bytes(m.data) == mit.DISABLE for m in msgs), i
    with pytest.raises(ActuatorError, match="no command for"):
        arm.command(np.zeros(4))


def test_a_silent_joint_fails_enable_naming_it(rig):
    cfgs = joint_cfgs(3, **dict(ARM_KEYS, enable_timeout_s=0.2))
    arm, (sim,), (spy,) = rig(cfgs)
    sim.motors[2].inject("no_reply")
    with pytest.raises(ActuatorError, match=r"no answer to disable \(FD\) within 0\.2 s from "
                                            r"joint 2 'slave2' \(dm-j4310 id 0x03"):
        arm.enable()
    assert not any(m.is_enabled() for m in sim.motors)
