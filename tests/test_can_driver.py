"""Drivers against the simulated drives over python-can's `virtual` bus, in one process.

A spy bus on the same channel records every frame, so the tests can check the bytes that went
out (all-zero command before enable, the disable frame after a safe stop or close).
"""

from __future__ import annotations

import math
import re
import time

import can
import pytest

from common.actuator import ACTUATORS, open_actuator
from common.errors import ActuatorError, ConfigError
from common.motors.protocols.mit import codec as mit
from common.motors.protocols.odrive import codec as od
from common.motors.driver import to_controller, to_drive
from common.motors.protocols.mit.driver import MitMotor
from common.motors.protocols.odrive.driver import OdriveMotor
from sim.drives.host import drive_class

SimMitMotor, SimOdrive = drive_class("mit"), drive_class("odrive")

from conftest_can import can_cfg, drain, drive_until_fault, run_for

pytestmark = [pytest.mark.system, pytest.mark.timeout(30)]

KINDS = [("mit", "dm-j4310", "0.6"), ("mit", "ak80-6", "0.6"), ("mit", "ak10-9", "0.6"),
         ("odrive", "dm-j4310", "0.6"), ("odrive", "dm-j4310", "0.5")]


def make(kind: str, cfg):
    sim = (SimMitMotor if kind == "mit" else SimOdrive)(cfg).start()
    motor = (MitMotor if kind == "mit" else OdriveMotor)(cfg, "slave")
    spy = can.Bus(interface="virtual", channel=cfg.can.channel)
    return sim, motor, spy


def disable_seen(kind: str, cfg, msgs) -> bool:
    if kind == "mit":
        prof = mit.PROFILES[cfg.can.profile]
        return any(m.arbitration_id == prof.cmd_id(cfg.can.motor_id) and bytes(m.data) == mit.DISABLE
                   for m in msgs)
    idle = od.set_axis_state(cfg.can.node_id, od.AxisState.IDLE)
    return any(m.arbitration_id == idle.arbitration_id and bytes(m.data) == idle.data for m in msgs)


@pytest.fixture(params=["thread", "poll"])
def rig(request):
    """Every driver test runs in both `can.io_mode`s (bus thread, or the caller's thread polls)."""
    made = []

    def _make(kind, **keys):
        keys.setdefault("io_mode", request.param)
        cfg = can_cfg(**keys)
        sim, motor, spy = make(kind, cfg)
        made.append((sim, motor, spy))
        return cfg, sim, motor, spy
    yield _make
    for sim, motor, spy in made:
        motor.close()
        sim.stop()
        spy.shutdown()


@pytest.mark.parametrize("kind,profile,fw", KINDS)
def test_enable_torque_read_back_disable(rig, kind, profile, fw):
    # the watchdogs and the missed-reply limit have their own tests; here a VM stall between two
    # commands must not fire one (it did: "no command for 0.053 s"; beside two busy loops "no
    # encoder estimate for 0.344 s", "no command for 0.607 s")
    cfg, sim, motor, spy = rig(kind, profile=profile, odrive_firmware=fw,
                               watchdog_timeout_s=5.0, sim__timeout_s=5.0,
                               reply_timeout_s=0.05, max_missed_replies=200)
    motor.enable()
    x0 = motor.read().position
    run_for(motor, 2.0, 0.15)
    fb = motor.read()
    assert fb.position > x0 + 0.5 and fb.velocity > 0 and not fb.fault
    run_for(motor, -4.0, 0.3)
    assert motor.read().velocity < 0
    motor.close()
    motor.close()                                   # idempotent
    msgs = drain(spy)
    assert disable_seen(kind, cfg, msgs)
    if kind == "mit":
        ids = [bytes(m.data) for m in msgs]
        limp = mit.torque_frame(mit.PROFILES[profile], 1, 0.0).data
        assert ids.index(limp) < ids.index(mit.ENABLE)     # all-zero command before enable
        assert not sim.enabled
    else:
        assert sim.state == od.AxisState.IDLE
        zero = od.set_input_torque(0, 0.0).data
        first_closed = next(i for i, m in enumerate(msgs) if m.arbitration_id == 0x07
                            and od.decode_u32(m.data) == 8)
        assert any(m.arbitration_id == 0x0E and bytes(m.data) == zero for m in msgs[:first_closed])
    with pytest.raises(ActuatorError, match="disabled|close"):
        motor.command(0.1)


def test_direction_scale_and_offset_on_the_wire(rig):
    cfg, sim, motor, spy = rig("mit", direction=-1, torque_nm_per_unit=0.5, zero_offset_deg=10.0,
                                 watchdog_timeout_s=1.0, sim__timeout_s=1.0)
    motor.enable()
    # the drive reads −(0 + 10) deg in rad, the controller 0
    assert sim.drive_state()[0] == pytest.approx(-math.radians(10.0))
    assert motor.read().position == pytest.approx(0.0, abs=0.05)
    drain(spy, 0.0)
    motor.command(2.0)                               # +2 units → −1 N·m at the drive
    time.sleep(0.01)
    sent = [m for m in drain(spy) if m.arbitration_id == 0x001]
    t = mit.unpack_command(mit.PROFILES["dm-j4310"].limits, bytes(sent[0].data)).t
    assert t == pytest.approx(-1.0, abs=mit.lsb(-10, 10, 12))
    run_for(motor, 2.0, 0.1)
    assert motor.read().velocity > 0                 # still positive in the controller's frame
    assert sim.v < 0 or sim.drive_state()[1] < 0


def test_torque_is_clamped(rig):
    cfg, sim, motor, spy = rig("mit", max_torque_nm=0.5, watchdog_timeout_s=1.0, sim__timeout_s=1.0)
    motor.enable()
    drain(spy, 0.0)
    motor.command(1000.0)
    time.sleep(0.01)
    sent = [m for m in drain(spy) if m.arbitration_id == 0x001]
    assert mit.unpack_command(mit.PROFILES["dm-j4310"].limits, bytes(sent[0].data)).t == \
        pytest.approx(0.5, abs=0.005)
    assert motor.status()["clamped"] == 1


def test_position_is_unwrapped_past_p_max(rig):
    cfg, sim, motor, spy = rig("mit", position_max_deg=5000.0, max_velocity_rad_s=30.0)
    p_max_deg = 12.5 * 180 / math.pi
    sim.x = p_max_deg - 5.0
    motor.enable()
    run_for(motor, 5.0, 0.4)
    fb = motor.read()
    assert fb.position > p_max_deg + 5.0             # wrapped on the wire, continuous here
    assert sim.drive_state()[0] > 12.5


def test_unwrapping_receiver_and_unit_round_trip():
    prof = mit.PROFILES["ak80-6"]                  # P_MAX 12.5 rad
    rx = mit.receiver(prof, 1, prof.reply_id(1), unwrap=True)
    got = [rx.receive(prof.reply_id(1), mit.pack_reply(prof, 1, p, 0.0, 0.0), False)
           for p in (12.0, 12.4, -12.4, -12.0, 12.4)]
    assert {k for k, *_ in got} == {mit.RX_STATE}
    # each reply within one 16-bit LSB (0.0004 rad) of its position, then the turns counted
    assert [round(p, 3) for _, _, p, _ in got] == [12.0, 12.4, 12.6, 13.0, 12.4]
    assert [round(fb.p, 3) for _, fb, _, _ in got] == [12.0, 12.4, -12.4, -12.0, 12.4]
    cfg = can_cfg(direction=-1, zero_offset_deg=3.0, torque_nm_per_unit=0.2)
    x, v, t = to_controller(cfg.can, *to_drive(cfg.can, 12.0, -4.0, 1.5))
    assert (x, v, t) == pytest.approx((12.0, -4.0, 1.5))


def test_open_actuator_by_name():
    assert ACTUATORS["mit"].startswith("common.motors.protocols.mit:")
    cfg = can_cfg()
    with SimMitMotor(cfg), open_actuator("mit", cfg, "master") as m:
        m.enable()
        m.command(0.5)
        assert m.read().fault == ""
    with pytest.raises(ConfigError, match="not one of"):
        open_actuator("canopen", cfg, "master")


def test_no_motor_enable_fails_in_one_line():
    cfg = can_cfg(enable_timeout_s=0.1)
    with MitMotor(cfg, "master") as m:
        with pytest.raises(ActuatorError, match=r"motor 'master' .*no answer to disable \(FD\) within 0.1 s"):
            m.enable()


def test_bad_interface_is_a_config_error():
    cfg = can_cfg(interface="nosuchbus")
    with pytest.raises(ConfigError, match="'nosuchbus' is not a python-can interface"):
        MitMotor(cfg, "master")


# -- safe stops -------------------------------------------------------------------------------

FAULTS = [
    ("mit", "dm-j4310", "no_reply", r"replies missed in a row \(max_missed_replies 5"),
    ("mit", "dm-j4310", "error", r"drive status 0xA \(over-current\)"),
    ("mit", "ak80-6", "error", r"drive error code 2 \(over-current\)"),
    ("mit", "dm-j4310", "over_temperature", r"temperature 100 °C above max_temperature_c 80"),
    ("mit", "ak60-6", "over_temperature", r"temperature 100 °C above max_temperature_c 80"),
    ("mit", "dm-j4310", "bus_error", r"bus errors \(max_bus_errors 3\); last: error frame"),
    ("odrive", "dm-j4310", "no_reply", r"no encoder estimate for .* max_missed_replies 5"),
    ("odrive", "dm-j4310", "error", r"axis error 0x00000020 \(DRV_FAULT\)"),
    ("odrive", "dm-j4310", "over_temperature", r"temperature|MOTOR_OVER_TEMP"),
    ("odrive", "dm-j4310", "bus_error", r"bus errors \(max_bus_errors 3\)"),
]


@pytest.mark.parametrize("kind,profile,fault,reason", FAULTS)
def test_fault_is_a_safe_stop_with_the_disable_frame_on_the_bus(rig, kind, profile, fault, reason):
    cfg, sim, motor, spy = rig(kind, profile=profile, max_missed_replies=5, max_bus_errors=3,
                               sim__heartbeat_period_s=0.01)
    motor.enable()
    run_for(motor, 0.5, 0.02)
    drain(spy, 0.0)
    sim.inject(fault)
    msg = drive_until_fault(motor, 0.5)
    assert re.search(reason, msg), msg
    assert msg.startswith("motor 'slave' (")
    assert motor.read().fault == msg
    assert disable_seen(kind, cfg, drain(spy))


def test_host_watchdog_stops_a_silent_loop(rig):
    cfg, sim, motor, spy = rig("mit", watchdog_timeout_s=0.02)
    motor.enable()
    motor.command(0.5)
    drain(spy, 0.0)
    end = time.perf_counter() + 2.0
    while not motor.read().fault and time.perf_counter() < end:
        time.sleep(0.005)
    # (how long past the 0.02 s: a loaded host's stall may make it more than 0.1)
    assert re.search(r"no command for \d+\.\d+ s \(watchdog_timeout_s 0.02\)", motor.read().fault)
    assert disable_seen("mit", cfg, drain(spy))
    assert not sim.enabled


def test_velocity_and_soft_position_limits(rig):
    cfg, sim, motor, spy = rig("mit", max_velocity_rad_s=0.2)
    motor.enable()
    msg = drive_until_fault(motor, 5.0)
    assert re.search(r"velocity 0\.2\d* rad/s beyond max_velocity_rad_s 0.2|velocity .* beyond", msg)
    cfg, sim, motor, spy = rig("mit", position_max_deg=2.0)
    motor.enable()
    msg = drive_until_fault(motor, 2.0)
    assert "outside the soft limits [-720, 2] deg" in msg
    assert disable_seen("mit", cfg, drain(spy))


def test_enable_refused_outside_soft_limits(rig):
    cfg, sim, motor, spy = rig("mit", position_min_deg=10.0)
    with pytest.raises(ActuatorError, match="outside the soft limits"):
        motor.enable()


def test_exception_inside_with_disables(rig):
    cfg = can_cfg()
    spy = can.Bus(interface="virtual", channel=cfg.can.channel)
    with SimMitMotor(cfg) as sim:
        with pytest.raises(ZeroDivisionError):
            with MitMotor(cfg, "master") as m:
                m.enable()
                m.command(1.0)
                1 / 0
        end = time.perf_counter() + 1.0
        while sim.enabled and time.perf_counter() < end:
            time.sleep(0.002)
        assert not sim.enabled
    assert disable_seen("mit", cfg, drain(spy))
    spy.shutdown()


# -- the simulated drives' own behaviour -------------------------------------------------------

def test_sim_damiao_disables_itself_when_commands_stop():
    cfg = can_cfg(sim__timeout_s=0.02)
    prof = mit.PROFILES["dm-j4310"]
    with SimMitMotor(cfg) as sim, can.Bus(interface="virtual", channel=cfg.can.channel) as bus:
        bus.send(can.Message(arbitration_id=0x001, data=mit.ENABLE, is_extended_id=False))
        r = bus.recv(0.5)
        assert r.arbitration_id == 0x011 and mit.unpack_reply(prof, bytes(r.data)).status == 1
        time.sleep(0.1)
        f = mit.dm_refresh(1)
        bus.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
        r = bus.recv(0.5)
        assert mit.unpack_reply(prof, bytes(r.data)).status == mit.DM_TIMEOUT
        assert not sim.enabled


def test_damiao_drive_timeout_register_written_at_enable(rig):
    # 200 ms: beyond a loaded host's stall between the enable and the command
    cfg, sim, motor, spy = rig("mit", drive_timeout_ms=200.0)
    motor.enable()
    assert sim.registers[mit.DM_RID_TIMEOUT] == 4000
    motor.command(0.1)
    assert not motor.read().fault


def test_sim_odrive_watchdog_disarms_and_the_driver_says_so(rig):
    cfg, sim, motor, spy = rig("odrive", sim__timeout_s=0.03, watchdog_timeout_s=5.0,
                               sim__heartbeat_period_s=0.01)
    motor.enable()
    motor.command(0.2)
    end = time.perf_counter() + 2.0
    while not motor.read().fault and time.perf_counter() < end:
        time.sleep(0.005)
    assert "WATCHDOG_TIMER_EXPIRED" in motor.read().fault
    assert sim.state == od.AxisState.IDLE


def test_six_byte_replies_are_accepted(rig):
    cfg, sim, motor, spy = rig("mit", profile="ak80-6", sim__reply_dlc=6)
    motor.enable()
    run_for(motor, 2.0, 0.1)
    assert motor.read().velocity > 0 and math.isnan(motor.status()["temperature_c"])


# -- can.io_mode = "poll": the caller's thread owns the bus -------------------------------------

@pytest.mark.parametrize("kind", ["mit", "odrive"])
def test_poll_mode_receives_only_in_read_and_stops_safely_without_replies(kind):
    # the test pauses 50 ms without commanding (to show nothing is received outside read()): a
    # host or drive watchdog of the same 50 ms would race it (the drive's did, once in CI: it
    # disabled itself, status 0xD); the watchdogs have their own tests
    cfg = can_cfg(io_mode="poll", max_missed_replies=5, odrive_poll_encoder=True,
                  watchdog_timeout_s=0.5, sim__timeout_s=0.5)
    sim, motor, spy = make(kind, cfg)
    try:
        motor.enable()                         # pumps the bus itself while it waits
        x0 = motor.read().position
        replies = motor.status()["replies"]
        motor.command(2.0)
        time.sleep(0.05)                       # the reply is on the bus, nobody has read it
        assert motor.status()["replies"] == replies
        fb = motor.read()                      # this receives it
        assert fb.fresh and motor.status()["replies"] > replies
        # 50 measured cycles and some motion: 0.15 s on a quiet host, longer on a loaded one
        # (fewer loop turns, and the simulated rotor drops time past a 50-ms stall)
        end = time.perf_counter() + 10.0
        while time.perf_counter() < end:
            run_for(motor, 2.0, 0.05)
            fb = motor.read()
            if fb.fault or (fb.position > x0 + 0.5 and motor.status()["cycle_us"]["n"] > 50):
                break
        assert fb.position > x0 + 0.5 and not fb.fault
        assert motor.status()["cycle_us"]["n"] > 50
        drain(spy, 0.0)
        sim.inject("no_reply")
        msg = drive_until_fault(motor, 0.5)
        assert re.search(r"replies missed in a row|no encoder estimate", msg), msg
        assert disable_seen(kind, cfg, drain(spy))
        assert motor.read().fault == msg
    finally:
        motor.close()
        sim.stop()
        spy.shutdown()


def test_io_mode_is_checked():
    with pytest.raises(ConfigError, match="io_mode"):
        can_cfg(io_mode="interrupt")


def test_the_shared_clamp_and_send_checks():
    """One helper for the single driver and the arm: direction and scale, clamp at ±max."""
    from common.motors.driver import check_commandable, clamp_torque_nm
    c = can_cfg(direction=-1, torque_nm_per_unit=0.5, max_torque_nm=2.0).can
    assert clamp_torque_nm(c, 3.0) == (-1.5, False)
    assert clamp_torque_nm(c, -4.0) == (2.0, False)          # exactly at the limit: not clamped
    assert clamp_torque_nm(c, 5.0) == (-2.0, True)
    assert clamp_torque_nm(c, -1e9) == (2.0, True)
    check_commandable("m", "", True, "command(1.0)")
    with pytest.raises(ActuatorError, match="^m: command\\(1.0\\) while disabled; call enable"):
        check_commandable("m", "", False, "command(1.0)")
    with pytest.raises(ActuatorError, match="^over-temperature$"):
        check_commandable("m", "over-temperature", True, "command(1.0)")   # the fault wins
    with pytest.raises(ActuatorError, match="^over-temperature$"):
        check_commandable("m", "over-temperature", False, "command(1.0)")
