"""Each CAN failure is one line that says what to do, never a traceback: a missing interface,
one that is down, a full transmit queue (ENOBUFS), a bus-off, and a bus where nothing answers.
They are injected by the project's own python-can interface `teleop_fault`
(sim/drives/fault_bus.py: python-can's virtual and udp_multicast buses cannot fail), opened by
name through python-can's entry point as a real interface is. A bus fault is worded "bus fault"
and a motor fault "motor fault"; both exit 3, as README's table gives."""

from __future__ import annotations

import uuid

import pytest

from common.cli.main import EXIT_MOTOR_FAULT, main

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]

FIX = {
    "missing": "check the adapter and its name (`ip link show`), then `sudo ip link set",
    "down": "is down (or bus-off): `sudo ip link set",
    "enobufs": "txqueuelen 1000`",
    "busoff": "restart-ms 100` brings it back",
}


def run(capsys, fault: str, *argv: str) -> tuple[int, str, str]:
    ch = f"{fault}:{uuid.uuid4().hex[:6]}"
    rc = main([*argv, "--interface", "teleop_fault", "--channel", ch])
    got = capsys.readouterr()
    assert "Traceback" not in got.err + got.out
    return rc, got.out, got.err.strip()


def one_bus_fault(rc: int, err: str, fault: str) -> None:
    assert rc == EXIT_MOTOR_FAULT, err
    assert "\n" not in err and err.startswith("teleop: bus fault: CAN bus teleop_fault:")
    assert FIX[fault] in err, err


COMMANDS = {"scan-mit": ["can", "scan", "--last-id", "2"],
            "scan-odrive": ["can", "scan", "--protocol", "odrive", "--listen-s", "0.1"],
            "regs": ["can", "regs"], "zero": ["can", "zero"]}
# an ODrive scan only listens: it sends nothing that a bus-off could answer
CASES = [(f, c) for f in sorted(FIX) for c in COMMANDS if (f, c) != ("busoff", "scan-odrive")]


@pytest.mark.parametrize("fault, name", CASES)
def test_each_bus_failure_of_each_command_is_one_line_saying_what_to_do(capsys, fault, name):
    command = COMMANDS[name]
    rc, _, err = run(capsys, fault, *command)
    if fault in ("down", "enobufs") and "odrive" in command:
        assert rc == 1 and err == ""        # listening needs no send: nothing to fail
        return
    one_bus_fault(rc, err, fault)


def test_a_check_over_a_full_queue_says_the_bus_not_the_motor(capsys):
    rc, out, _ = run(capsys, "enobufs", "can", "check", "--yes", "--json", "--skip-registers")
    assert rc == 1
    assert "could not be sent" in out and "txqueuelen 1000" in out and "no answer" not in out


def test_nothing_answering_is_named_with_what_to_check(capsys):
    rc, out, err = run(capsys, "silent", "can", "scan", "--last-id", "2")
    assert rc == 1 and "0 found" in out and "check power, wiring, termination" in out
    rc, out, err = run(capsys, "silent", "can", "regs")
    assert rc == 1 and "no answer on 0x7FF (check power, wiring, termination" in out
    rc, out, err = run(capsys, "silent", "can", "zero", "--set", "can.registers_readable=false")
    last = err.splitlines()[-1]                     # after the warning: its ranges unchecked
    assert rc == EXIT_MOTOR_FAULT and last.startswith("teleop: motor fault: motor id 0x01: no "
                                                      "reply") and "termination" in last


def test_a_side_whose_bus_is_missing_says_bus_fault_before_the_wait(capsys, tmp_path):
    rc = main(["slave", "--status", "never", "--set", 'actuator.kind="mit"',
               "--set", 'can.interface="teleop_fault"', "--set", 'can.channel="missing:x"',
               "--set", f'runtime.log_dir="{tmp_path}"', "--set", "runtime.wait_for_peer_s=30"])
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("teleop:")]
    assert rc == EXIT_MOTOR_FAULT and len(err) == 1
    one_bus_fault(rc, err[0], "missing")


def test_a_running_sides_bus_errors_are_a_bus_fault_line():
    from common.runtime.faults import own_reason
    bus = own_reason("slave", "motor 'slave' (...): 11 bus errors (max_bus_errors 10); last: "
                              "send of 0x001 … failed: No buffer space available")
    motor = own_reason("slave", "motor 'slave' (...): drive status 0xA (over-current)")
    assert bus.startswith("slave: bus fault: CAN bus errors (")
    assert motor.startswith("slave: motor fault: drive error (")


@pytest.mark.parametrize("proto", ["mit", "odrive"])
def test_can_disable_from_another_handle_stops_a_running_motor_with_one_line(capsys, proto):
    """`teleop can disable` on its own bus handle while a driver holds the bus: the drive
    disables, and the driver's next read says it was disabled from elsewhere."""
    import time

    from common.actuator import open_actuator
    from common.config import load_config
    from sim.drives.host import make_sim_can_motor
    ch = f"dis-{uuid.uuid4().hex[:8]}"
    # no command while `teleop can disable` runs in this thread: the watchdogs out of the way
    cfg = load_config(None, [f'actuator.kind="{proto}"', f'can.channel="{ch}"',
                             "can.watchdog_timeout_s=10", "can.reply_timeout_s=0.05",
                             "can.max_missed_replies=1000", "can.sim.timeout_s=10"])
    with make_sim_can_motor(proto, cfg) as drive, open_actuator(proto, cfg, "slave") as m:
        m.enable()
        assert drive.is_enabled()
        assert main(["can", "disable", "--channel", ch, "--protocol", proto]) == 0
        assert f"disabled {'MIT' if proto == 'mit' else 'ODrive'} drive" in capsys.readouterr().out
        fault = ""
        for _ in range(500):                            # ticks until the driver sees it
            fb = m.read()
            if fb.fault:
                fault = fb.fault
                break
            m.command(0.0)
            time.sleep(0.002)
        assert not drive.is_enabled()
    assert "disabled from elsewhere (`teleop can disable`" in fault, fault


def test_can_disable_all_reaches_every_drive_a_scan_finds(capsys):
    from common.config import load_config
    from sim.drives.host import SimBus
    ch = f"dis-{uuid.uuid4().hex[:8]}"
    base = load_config(None, [f'can.channel="{ch}"'])
    import dataclasses
    cfgs = [dataclasses.replace(base, can=dataclasses.replace(base.can, motor_id=i))
            for i in (2, 5, 7)]
    with SimBus("mit", cfgs) as host:
        assert main(["can", "disable", "--channel", ch, "--all", "--last-id", "8", "--json"]) == 0
        import json
        got = json.loads(capsys.readouterr().out)
    ids = sorted(d["motor_id"] for d in got["disabled"])
    assert ids == [1, 2, 5, 7]            # the configured id 1 (none there) and each one found
    assert all(m.received >= 1 for m in host.motors)
