"""`teleop can set-id`: one drive at a time gets the config's ESC_ID and MST_ID, stored to flash,
with a scan before and after. Simulated Damiao drives keep RAM and flash apart and take a new
ESC_ID at power-up, so a power cycle shows whether the ids survive. Two drives on one id are
refused before any write. Real `teleop` entry points in this process (python-can's virtual bus
reaches the simulated drives)."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import pytest

from common.cli.main import main
from common.config import load_config
from common.motors.protocols.mit import codec as mit
from sim.drives.host import make_sim_can_motor

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
DM = DEPLOY / "master-can-dm4310.toml"
AK = DEPLOY / "master-can-ak80-6.toml"
OD = DEPLOY / "master-can-odrive.toml"


def sets(ch: str, *more: str) -> list[str]:
    keys = ['can.interface="virtual"', f'can.channel="{ch}"', *more]
    return sum((["--set", k] for k in keys), [])


def drive(ch: str, motor_id: int = 1):
    """A DM-J4310 drive at factory registers (ESC_ID 1, MST_ID 0x11 unless `motor_id`)."""
    return make_sim_can_motor("mit", load_config(DM, ['can.interface="virtual"',
                                                      f'can.channel="{ch}"',
                                                      f"can.motor_id={motor_id}"]))


# a loaded host's simulated drive may answer later than the 10 ms a real one gets: a reply
# missed in the scan before would hide a second drive on the id
WAIT = ["--wait-s", "0.05"]


def set_id(*args: str) -> list[str]:
    return ["can", "set-id", "--config", str(DM), "--last-id", "4", *WAIT, *args]


def scan_ids(capsys, ch: str, reply_id: int = -1) -> list[tuple[int, int]]:
    """`teleop can scan`'s (id, reply id) pairs, replies matched on `reply_id` (-1: the
    profile's, id + 0x10)."""
    capsys.readouterr()
    main(["can", "scan", "--config", str(DM), "--last-id", "4", "--json", *WAIT,
          *sets(ch, f"can.reply_id={reply_id}")])
    return [(f["motor_id"], f["reply_id"]) for f in json.loads(capsys.readouterr().out)["found"]]


def test_the_new_ids_survive_a_power_cycle(capsys):
    ch = "ids-" + uuid.uuid4().hex[:8]
    with drive(ch) as d:
        rc = main(set_id("--to-id", "2", *sets(ch)))
        out = capsys.readouterr().out
        assert rc == 0, out
        assert d.saves == 1 and d.flash[mit.DM_RID_ESC_ID] == 2
        assert d.flash[mit.DM_RID_MST_ID] == 0x12          # the profile's for id 2
        before, after = out.index("scan before"), out.index("scan after")
        assert "id 0x01  replies on 0x11" in out[before:after]
        assert "writing ESC_ID (RID 8): 0x1 -> 0x2 (RAM)" in out
        assert "writing MST_ID (RID 7): 0x11 -> 0x12 (RAM)" in out
        assert "id 0x01  replies on 0x12" in out[after:]    # MST_ID at once, ESC_ID at power-up
        assert "takes the new ESC_ID at its next power-up" in out
        d.power_cycle()
        assert scan_ids(capsys, ch) == [(2, 0x12)]
        # already set: nothing written, no flash write
        assert main(set_id("--from-id", "2", "--to-id", "2", *sets(ch))) == 0
        assert "nothing written, flash not written" in capsys.readouterr().out
        assert d.saves == 1


def test_two_drives_on_one_id_are_refused_before_any_write(capsys):
    ch = "ids-" + uuid.uuid4().hex[:8]
    with drive(ch) as a, drive(ch) as b:
        rc = main(set_id("--to-id", "3", *sets(ch)))
        cap = capsys.readouterr()
        for d in (a, b):
            assert d.registers[mit.DM_RID_ESC_ID] == 1 and d.saves == 0
    assert rc == 2
    assert cap.out.count("id 0x01  replies on 0x11") == 2           # the scan shows both
    err = cap.err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert err.startswith("teleop: error: 2 answers at id 0x01") and \
        "power one drive at a time" in err


def test_an_id_already_taken_is_refused(capsys):
    ch = "ids-" + uuid.uuid4().hex[:8]
    with drive(ch) as a, drive(ch, motor_id=2) as b:
        rc = main(set_id("--to-id", "2", *sets(ch)))
        err = capsys.readouterr().err
        assert a.saves == 0 and b.saves == 0 and a.registers[mit.DM_RID_ESC_ID] == 1
    assert rc == 2 and "a drive already answers at id 0x02" in err


def test_no_drive_at_the_id_is_one_line_and_exit_1(capsys):
    ch = "ids-" + uuid.uuid4().hex[:8]
    with drive(ch, motor_id=5):
        rc = main(set_id("--to-id", "2", *sets(ch)))
    out = capsys.readouterr().out
    assert rc == 1 and "set-id FAILED: no drive answers at id 0x01" in out


def test_an_arm_joint_gets_its_own_ids(capsys, tmp_path):
    """On an arm, --joint I gives the one powered drive joint I's ids from [[joint]]."""
    ch = "ids-" + uuid.uuid4().hex[:8]
    arm = tmp_path / "arm.toml"
    arm.write_text("joints = 2\n[[joint]]\ncan.motor_id = 1\n[[joint]]\ncan.motor_id = 2\n"
                   "can.reply_id = 0x22\n")
    base = ["can", "set-id", "--config", str(DM), "--config", str(arm), "--last-id", "4", *WAIT,
            *sets(ch)]
    with drive(ch) as d:
        assert main(base) == 2
        assert "give --joint I" in capsys.readouterr().err
        assert main([*base, "--joint", "1"]) == 0
        d.power_cycle()
        assert scan_ids(capsys, ch, reply_id=0x22) == [(2, 0x22)]


@pytest.mark.parametrize("motor_file, says", [
    (AK, "can.profile 'ak80-6' has no register service"),
    (OD, "ODrive drives: an ODrive's node id is not set over CAN here"),
])
def test_drives_without_ids_to_set_say_so_in_one_line(capsys, motor_file, says):
    ch = "ids-" + uuid.uuid4().hex[:8]
    rc = main(["can", "set-id", "--config", str(motor_file), *sets(ch)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and says in err, err
