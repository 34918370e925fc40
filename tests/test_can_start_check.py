"""No torque before the drive is checked: `teleop master` / `slave` and `teleop can zero` read
every joint's range and mode registers before anything is enabled, and refuse (exit 2, one line
naming the joint, each register, the drive's and the config's value and the command that fixes
it) when they differ from the config. Simulated DM-J4310 drives start at factory registers, as
a new or power-cycled drive does; a drive that cannot be read is said once to be unchecked.
Real `teleop` entry points (in this process, so that python-can's virtual bus reaches the
simulated drive and a spy), no Zenoh peer."""

from __future__ import annotations

import uuid
from pathlib import Path

import can as pycan
import pytest

from common.cli.main import main
from common.config import load_config
from common.motors.protocols.mit import codec as mit
from sim.drives.host import make_sim_can_motor
from transport.ports import free_port

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
DM = DEPLOY / "master-can-dm4310.toml"            # VMAX 10 rad/s, TMAX 4 N·m
AK = DEPLOY / "master-can-ak80-6.toml"            # can.registers_readable = false


def bus(ch: str) -> list[str]:
    return ['can.interface="virtual"', f'can.channel="{ch}"']


def master(capsys, tmp_path, motor_file: Path, ch: str) -> tuple[int, list[str]]:
    """`teleop master` on `motor_file` over virtual bus `ch`, no peer: (exit code, stderr)."""
    sets = [*bus(ch), "runtime.wait_for_peer_s=0.5", f"link.session=chk-{ch}",
            f'zenoh.listen=["tcp/127.0.0.1:{free_port()}"]', 'zenoh.scouting="off"',
            f'runtime.log_dir="{tmp_path}"', "runtime.rt_priority=0", "runtime.lock_memory=false"]
    rc = main(["master", "--config", str(motor_file), "--status", "never",
               *sum((["--set", s] for s in sets), [])])
    return rc, capsys.readouterr().err.splitlines()


def seen(spy: pycan.BusABC) -> list[pycan.Message]:
    out = []
    while (m := spy.recv(timeout=0.05)) is not None:
        out.append(m)
    return out


def test_master_refuses_a_factory_drive_with_no_enable_and_no_torque(capsys, tmp_path):
    ch = "start-" + uuid.uuid4().hex[:8]
    drive_cfg = load_config(DM, bus(ch))          # the file's drive, at factory registers
    spy = pycan.Bus(interface="virtual", channel=ch)
    try:
        with make_sim_can_motor("mit", drive_cfg) as drive:
            rc, err = master(capsys, tmp_path, DM, ch)
            assert drive.registers[mit.DM_RID_TMAX] == 10.0       # factory: TMAX 10 N·m
            assert not drive.is_enabled() and drive.received == 0  # no MIT frame reached it
        frames = seen(spy)
    finally:
        spy.shutdown()
    assert rc == 2, err
    assert not any("Traceback" in line for line in err)
    line = err[-1]
    assert line.startswith("teleop: error: master (virtual:") and "not enabling" in line
    assert "drive register TMAX (RID 23) is 10 N·m, teleop's config needs 4" in line
    assert "drive register VMAX (RID 22) is 30 rad/s, teleop's config needs 10" in line
    assert "set can.t_max_nm to the drive's value, or write teleop's with `teleop can regs " \
           "--write`" in line
    # the spy saw the register reads on 0x7FF, and nothing on the motor's command id: no
    # enable (FC), no torque, not even a disable
    assert any(m.arbitration_id == mit.DM_SERVICE_ID for m in frames)
    assert not [m for m in frames if m.arbitration_id == drive_cfg.can.motor_id]


def test_after_regs_write_the_same_master_passes_the_check(capsys, tmp_path):
    ch = "start-" + uuid.uuid4().hex[:8]
    with make_sim_can_motor("mit", load_config(DM, bus(ch))) as drive:
        sets = sum((["--set", s] for s in bus(ch)), [])
        assert main(["can", "regs", "--config", str(DM), "--write", *sets]) == 0
        assert drive.registers[mit.DM_RID_TMAX] == 4.0
        capsys.readouterr()
        rc, err = master(capsys, tmp_path, DM, ch)
    assert rc == 2 and "was not heard within runtime.wait_for_peer_s" in err[-1], err   # no peer
    checked = [line for line in err if "registers checked" in line]
    assert len(checked) == 1 and f"(virtual:{ch}, motor_id 1): as configured" in checked[0]
    assert err.index(checked[0]) < min(i for i, line in enumerate(err) if "waiting" in line)


def test_a_drive_that_cannot_be_read_is_said_once_to_be_unchecked(capsys, tmp_path):
    ch = "start-" + uuid.uuid4().hex[:8]
    rc, err = master(capsys, tmp_path, AK, ch)     # nothing on the bus: nothing is read
    unchecked = [line for line in err if "its ranges are unchecked" in line]
    assert len(unchecked) == 1, err
    assert unchecked[0].startswith("master: warning: motor 0x01 (ak80-6): its registers are not "
                                   "read (can.registers_readable = false)")
    assert any("waiting" in line for line in err) and rc == 2


def test_can_zero_refuses_a_factory_drive_before_it_writes(capsys):
    ch = "start-" + uuid.uuid4().hex[:8]
    with make_sim_can_motor("mit", load_config(DM, bus(ch))) as drive:
        drive.x = 30.0                              # the joint sits at 30 deg
        rc = main(["can", "zero", "--config", str(DM), *sum((["--set", s] for s in bus(ch)), [])])
        assert drive.received == 0 and drive.p_zero == 0.0    # no FD, no FE
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err
    assert err.startswith("teleop: error: can zero (virtual:") and "TMAX" in err


def test_a_write_survives_a_power_cycle_only_when_saved(capsys, tmp_path):
    """`teleop can regs --write` is RAM: a power cycle (the e-stop cuts the supply) brings the
    factory values back and the master refuses again; with --save it stores them to flash (once
    a value changed, the drive disabled), and after a power cycle the master passes the check."""
    ch = "start-" + uuid.uuid4().hex[:8]
    regs = ["can", "regs", "--config", str(DM), "--write", *sum((["--set", s] for s in bus(ch)),
                                                                 [])]
    with make_sim_can_motor("mit", load_config(DM, bus(ch))) as drive:
        assert main(regs) == 0 and drive.saves == 0
        drive.power_cycle()
        assert drive.registers[mit.DM_RID_TMAX] == 10.0           # RAM lost: factory again
        capsys.readouterr()
        assert master(capsys, tmp_path, DM, ch)[0] == 2
        assert main([*regs, "--save"]) == 0 and drive.saves == 1
        assert "saved to flash (0xAA)" in capsys.readouterr().out
        assert main([*regs, "--save"]) == 0 and drive.saves == 1   # nothing changed: no write
        assert "nothing changed: flash not written" in capsys.readouterr().out
        drive.power_cycle()
        assert drive.registers[mit.DM_RID_TMAX] == 4.0
        rc, err = master(capsys, tmp_path, DM, ch)
    assert rc == 2 and "was not heard within" in err[-1]                # no peer, but checked
    assert any("registers checked" in line for line in err), err
