"""`can.interface = "teleop_sim"` (sim/drives/teleop_sim.py): the side's own driver opens it through
python-can's entry point and its registered simulated drive answers each frame in the sending
thread; the drive's timers run while the driver waits; an unserved channel is one line."""

from __future__ import annotations

import threading
import time
import uuid

import pytest

from common.config import load_config
from common.errors import ActuatorError
from common.motors.protocols.mit.driver import MitMotor
from common.motors.protocols.odrive.driver import OdriveMotor
from sim.drives import teleop_sim as sim_bus
from sim.drives.host import make_sim_can_motor
from sim.drives.pair import ROLE_CONFIGS

pytestmark = pytest.mark.system


def test_python_can_finds_the_interface_by_its_entry_point():
    """pyproject.toml's `can.interface` entry point: python-can itself opens the bus by name."""
    import can
    ch, cfg, drive = served("mit")
    try:
        with can.Bus(interface="teleop_sim", channel=ch) as bus:
            assert isinstance(bus, sim_bus.SimDriveBus) and bus.drives is drive
            bus.send(can.Message(arbitration_id=cfg.can.motor_id, data=bytes([0xFF] * 7 + [0xFD]),
                                 is_extended_id=False))
            reply = bus.recv(timeout=0.1)              # the drive answered the disable frame
            assert reply is not None and reply.arbitration_id == cfg.can.motor_id + 0x10
    finally:
        sim_bus.unregister(ch)


def served(protocol: str, *sets: str):
    ch = f"sb-{uuid.uuid4().hex[:8]}"
    cfg = load_config(ROLE_CONFIGS["master"], [f'can.interface="{sim_bus.INTERFACE}"',
                                               f'can.channel="{ch}"', f'actuator.kind="{protocol}"',
                                               "can.sim.operator=false", *sets])
    drive = make_sim_can_motor(protocol, cfg, sim_bus.Unwired())
    sim_bus.register(ch, drive)
    return ch, cfg, drive


@pytest.mark.parametrize("protocol, cls", [("mit", MitMotor), ("odrive", OdriveMotor)])
def test_the_driver_drives_a_registered_drive_in_its_own_thread(protocol, cls):
    ch, cfg, drive = served(protocol)
    try:
        with cls(cfg, "master") as m:         # opened by name: python-can's entry point
            assert m._bus.channel_info == f"teleop_sim:{ch}"
            m.enable()
            first = m.read().position
            for _ in range(200):              # a gentle push for 0.2 s: the plant moves as driven
                m.read()
                m.command(0.5)
                time.sleep(0.001)
            moved = m.read().position - first
            # no drive thread: it answers in this one
            assert not {t.name for t in threading.enumerate()} & {"sim-can-motor", "sim-can-bus"}
        assert moved > 0.01, moved
        assert drive.received >= 200 and drive.replies >= 200
        assert not drive.is_enabled()                      # close() disabled it
    finally:
        sim_bus.unregister(ch)


def test_the_drives_watchdog_runs_while_the_driver_only_waits():
    # a timeout longer than a stall of this process between the enable and the first check
    ch, cfg, drive = served("mit", "can.sim.timeout_s=0.5")
    try:
        with MitMotor(cfg, "master") as m:
            m.enable()
            m.read()
            assert drive.is_enabled()
            m._bus.recv(timeout=0.8)                      # no command for longer than its timeout
            assert not drive.is_enabled()
    finally:
        sim_bus.unregister(ch)


def test_a_channel_no_drive_serves_is_one_line():
    cfg = load_config(ROLE_CONFIGS["master"], [f'can.interface="{sim_bus.INTERFACE}"',
                                               'can.channel="nobody-here"'])
    with pytest.raises(ActuatorError) as err:
        MitMotor(cfg, "master")
    assert "nobody-here" in str(err.value) and "sim.drives.side" in str(err.value)
    assert "\n" not in str(err.value)
