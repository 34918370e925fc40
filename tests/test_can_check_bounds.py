"""`teleop can check` bounds its own motion, checks the direction with --expect, reads the
Damiao registers; `teleop can zero` and `teleop can regs`. Simulated drives on virtual buses."""

from __future__ import annotations

import json
import time
import uuid

import can as pycan
import pytest

from common.cli.main import main
from common.config import load_config
from common.motors.protocols.mit import codec as mit
from common.motors.driver import to_message
from common.motors.protocols.mit.driver import MitMotor
from common.motors.frame import Frame
from sim.drives.host import drive_class

SimMitMotor, SimOdrive = drive_class("mit"), drive_class("odrive")

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]

LIGHT = ("can.sim.inertia_kg_m2=2e-4",)                 # an unloaded rotor, no friction
HEAVY = ("can.sim.inertia_kg_m2=0.07", "can.sim.damping_nm_s_rad=0.05",
         "can.sim.coulomb_nm=0.02")                      # 5x the paper's joint, with friction


SET_UP = ('can.sim.registers="config"',)                 # the drive's registers: these keys'


def chan() -> str:
    return "chk-" + uuid.uuid4().hex[:8]


def sim(proto: str, ch: str, *sets: str):
    cfg = load_config(None, [f'can.channel="{ch}"', *sets])
    return (SimMitMotor if proto == "mit" else SimOdrive)(cfg)


def check(capsys, ch: str, *extra: str) -> tuple[int, dict]:
    # a loaded 2-core test host can stall a loop for tens of ms: the host watchdog is not
    # what these tests are about
    rc = main(["can", "check", "--yes", "--channel", ch, "--json", "--set", "can.watchdog_timeout_s=2.0",
               "--set", "can.reply_timeout_s=0.05", "--set", "can.max_missed_replies=200",
               *extra])
    return rc, json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("proto", ["mit", "odrive"])
# the light rotor reaches a bound within tens of ms and must be braked at once: a deadline, which
# a loaded host's stall misses (the joint ended 20.7 deg out beside two busy loops), so realtime
@pytest.mark.parametrize("plant", [pytest.param(LIGHT, marks=pytest.mark.realtime), HEAVY],
                         ids=["light", "heavy"])
def test_check_passes_within_its_bounds(capsys, proto, plant):
    ch = chan()
    with sim(proto, ch, *plant):
        rc, rep = check(capsys, ch, "--protocol", proto)
    assert rc == 0, rep["problems"]
    assert rep["fault"] == "" and rep["moved_deg"] > 0.3
    assert rep["peak_speed_rad_s"] < 20.0                      # can.max_velocity_rad_s
    assert abs(rep["final_deg"]) <= rep["max_angle_deg"]
    # the light rotor is stopped by a bound of the check (at 0.05 N·m it would pass 20 rad/s
    # within a second), the heavy one by neither
    assert rep["stop"] in (("speed bound", "angle bound") if plant is LIGHT else ("ramp end",))


def test_check_refuses_a_torque_out_of_range(capsys):
    for t in ("0", "1.5", "-3", "nan"):
        assert main(["can", "check", "--channel", chan(), "--torque-nm", t]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"teleop: error: --torque-nm {t}") and "\n" not in err


@pytest.mark.parametrize("proto", ["mit", "odrive"])
def test_expect_catches_a_wrong_direction(capsys, proto):
    # the simulated operator stands for a hand moving the joint + from the enable on, then
    # letting go
    hand = ('operator.kind="script"', "operator.script=[[0.0, 0.0], [0.3, 8.0], [0.5, 8.0]]",
            "operator.stiffness=2.0", "operator.damping=0.1", "can.sim.operator=true", *HEAVY,
            # the drives' own watchdogs beyond a loaded host's stalls (an ODrive's, and the
            # TIMEOUT a Damiao is given at enable)
            "can.sim.timeout_s=0.5")
    # --no-motion: the torque ramp's own motion is judged in the tests above; here the hand's
    # direction alone (on a loaded host the simulated drive loses plant time past its 50-ms
    # stall bound, and the heavy joint moved 0.09 deg of the 0.3 the ramp check wants)
    lenient = ("--set", "can.drive_timeout_ms=500", "--no-motion")
    ch = chan()
    with sim(proto, ch, *hand):
        rc, rep = check(capsys, ch, "--protocol", proto, "--expect", "+", *lenient)
    assert rc == 0, rep["problems"]
    assert rep["hand_moved_deg"] >= 2.0
    ch = chan()
    with sim(proto, ch, *hand):
        rc, rep = check(capsys, ch, "--protocol", proto, "--expect", "+", *lenient,
                        "--set", "can.direction=-1")
    assert rc == 1
    assert len(rep["problems"]) == 1
    assert rep["problems"][0].startswith("wrong direction") and "can.direction = 1" in \
        rep["problems"][0]


def test_check_fails_on_a_register_range_mismatch(capsys):
    ch = chan()
    with sim("mit", ch, *SET_UP, "can.p_max_rad=0.5", "can.t_max_nm=2.0"):   # its registers
        rc, rep = check(capsys, ch)                                  # teleop: 12.5 rad, 10 N·m
    assert rc == 1 and "motor" not in rep                           # nothing was enabled
    assert [p.split(" is ")[0] for p in rep["problems"]] == \
        ["drive register PMAX (RID 21)", "drive register TMAX (RID 23)"]
    assert "needs 12.5" in rep["problems"][0] and "can.p_max_rad" in rep["problems"][0]
    ch = chan()
    with sim("mit", ch, *SET_UP, "can.reply_id=0x21"):
        rc, rep = check(capsys, ch)
    assert rc == 1 and rep["problems"][0].startswith("drive register MST_ID (RID 7) is 0x21")


def test_regs_reads_and_writes_only_with_write(capsys):
    ch = chan()
    with sim("mit", ch, *SET_UP, "can.p_max_rad=0.5", "can.sim.timeout_s=0") as drive:
        assert main(["can", "regs", "--channel", ch, "--json"]) == 1
        rep = json.loads(capsys.readouterr().out)
        assert rep["registers"]["PMAX"]["drive"] == 0.5 and rep["wrote"] == []
        assert rep["registers"]["PMAX"]["teleop"] == 12.5 and not rep["registers"]["PMAX"]["ok"]
        assert drive.prof.limits.p_max == 0.5                  # read only: nothing changed
        assert main(["can", "regs", "--channel", ch, "--write",
                     "--set", "can.drive_timeout_ms=20"]) == 0
        out = capsys.readouterr().out
        assert "writing PMAX (RID 21): 0.5 -> 12.5" in out
        assert "writing TIMEOUT (RID 9): 0 -> 400" in out
        assert drive.prof.limits.p_max == 12.5 and drive.timeout_s() == pytest.approx(0.02)
        rc, rep = check(capsys, ch, "--set", "can.drive_timeout_ms=20")
        assert rc == 0, rep["problems"]


@pytest.mark.parametrize("proto", ["mit", "odrive"])
def test_zero(capsys, proto):
    ch = chan()
    with sim(proto, ch, *HEAVY) as drive:
        drive.x = 30.0                                           # the joint sits at 30 deg
        assert main(["can", "zero", "--channel", ch, "--protocol", proto, "--json"]) == 0
        rep = json.loads(capsys.readouterr().out)
        if proto == "mit":
            assert rep["before_rad"] == pytest.approx(0.5236, abs=1e-3)
            assert abs(rep["after_rad"]) < 1e-3
        else:                                   # ODrive: the offset for the config instead
            assert rep["zero_offset_deg"] == pytest.approx(30.0, abs=1e-3)
        assert main(["can", "zero", "--channel", ch, "--protocol", proto, "--software"]) == 0
        out = capsys.readouterr().out
        assert "zero_offset_deg = " in out
        off = float(out.split("zero_offset_deg = ")[1].split()[0])
        assert off == pytest.approx(0.0 if proto == "mit" else 30.0, abs=0.05)   # the 16-bit field


def test_a_late_register_reply_is_not_taken_for_a_state():
    """A register reply on the drive's reply id while the driver runs (another tool's read
    answered late) must not read as "drive reports disabled"."""
    ch = chan()
    cfg = load_config(None, [f'can.channel="{ch}"', "can.watchdog_timeout_s=2.0",
                             "can.sim.inertia_kg_m2=0.0143", "can.reply_timeout_s=0.05",
                             "can.max_missed_replies=200"])
    spy = pycan.Bus(interface="virtual", channel=ch)
    try:
        with SimMitMotor(cfg), MitMotor(cfg, "master") as m:
            m.enable()
            for _ in range(20):
                m.read()
                m.command(0.1)
                spy.send(to_message(Frame(0x11, bytes((1, 0, mit.DM_OP_READ, mit.DM_RID_PMAX))
                                          + bytes(4))))
                time.sleep(0.002)
            # the driver counts a frame when its bus thread has read it: a loaded host may
            # still have the last few in flight
            end = time.monotonic() + 2.0
            while m.status()["foreign"] < 20 and time.monotonic() < end:
                m.read()
                m.command(0.1)
                time.sleep(0.002)
            assert m.read().fault == ""
            assert m.status()["foreign"] >= 20
    finally:
        spy.shutdown()
