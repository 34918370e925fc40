"""`teleop can scan`, `teleop can check` and `teleop bench can` on virtual buses."""

from __future__ import annotations

import json
import time
import uuid
from pathlib import Path

import pytest

from common.cli.main import main
from common.config import load_config
from sim.drives.host import drive_class

SimMitMotor, SimOdrive = drive_class("mit"), drive_class("odrive")

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]
DEPLOY = Path(__file__).resolve().parents[1] / "deploy"


def chan() -> str:
    return "cli-" + uuid.uuid4().hex[:8]


def sim_cfg(ch: str, *sets: str):
    return load_config(None, [f'can.channel="{ch}"', *sets])


def test_scan_finds_exactly_the_mit_motors_present(capsys):
    ch = chan()
    with SimMitMotor(sim_cfg(ch)), SimMitMotor(sim_cfg(ch, "can.motor_id=3")):
        assert main(["can", "scan", "--channel", ch, "--last-id", "6", "--json"]) == 0
    found = json.loads(capsys.readouterr().out)["found"]
    assert [f["motor_id"] for f in found] == [1, 3]
    assert [f["reply_id"] for f in found] == [0x11, 0x13]


def test_scan_honours_the_configured_reply_id(capsys):
    ch = chan()
    with SimMitMotor(sim_cfg(ch, "can.reply_id=0", 'can.sim.registers="config"')):  # MST_ID 0
        assert main(["can", "scan", "--channel", ch, "--last-id", "3", "--json"]) == 1
        capsys.readouterr()
        assert main(["can", "scan", "--channel", ch, "--last-id", "3", "--set", "can.reply_id=0",
                     "--json"]) == 0
    found = json.loads(capsys.readouterr().out)["found"]
    assert [(f["motor_id"], f["reply_id"]) for f in found] == [(1, 0)]


def test_scan_cubemars_and_odrive(capsys):
    ch = chan()
    with SimMitMotor(sim_cfg(ch, 'can.profile="ak80-6"', "can.motor_id=2")):
        # a reply wait beyond a loaded host's stalls of the drive's thread (the default 10 ms
        # is a real bus's)
        assert main(["can", "scan", "--channel", ch, "--profile", "ak80-6", "--wait-s", "0.3",
                     "--last-id", "4", "--json"]) == 0
    assert [f["motor_id"] for f in json.loads(capsys.readouterr().out)["found"]] == [2]
    ch = chan()
    with SimOdrive(sim_cfg(ch, "can.node_id=7", "can.sim.heartbeat_period_s=0.02")):
        assert main(["can", "scan", "--channel", ch, "--protocol", "odrive", "--listen-s", "0.5",
                     "--json"]) == 0
    assert [f["node_id"] for f in json.loads(capsys.readouterr().out)["found"]] == [7]


def test_scan_of_an_empty_bus_finds_nothing(capsys):
    assert main(["can", "scan", "--channel", chan(), "--last-id", "3"]) == 1
    assert "0 found" in capsys.readouterr().out


@pytest.mark.parametrize("proto", ["mit", "odrive"])
def test_check_passes_on_a_healthy_motor(capsys, proto):
    ch = chan()
    # a loaded test host stalls a loop for tens of ms: the host watchdog, the reply timeout
    # and the drive's own timeout are not what this test is about
    # (a stall of 0.83 s was seen beside two busy loops)
    lenient = ["can.watchdog_timeout_s=2.0", "can.reply_timeout_s=0.05", "can.max_missed_replies=200",
               "can.drive_timeout_ms=2000"]
    with (SimMitMotor if proto == "mit" else SimOdrive)(sim_cfg(ch, "can.sim.timeout_s=2.0")) as sim:
        assert main(["can", "check", "--yes", "--channel", ch, "--protocol", proto, "--json",
                     *sum((["--set", s] for s in lenient), [])]) == 0
        rep = json.loads(capsys.readouterr().out)
        assert rep["ok"] and rep["moved_deg"] > 0 and rep["fault"] == ""
        energised = lambda: getattr(sim, "enabled", False) or getattr(sim, "state", 1) != 1
        end = time.monotonic() + 1.0
        while energised() and time.monotonic() < end:
            time.sleep(0.002)
        assert not energised()                 # the check left the drive disabled


def test_check_reports_a_faulty_motor(capsys):
    ch = chan()
    with SimMitMotor(sim_cfg(ch, 'can.sim.fault="over_temperature"')):
        assert main(["can", "check", "--yes", "--channel", ch, "--json"]) == 1
    rep = json.loads(capsys.readouterr().out)
    assert not rep["ok"] and "temperature 100 °C" in rep["error"]


def test_check_with_no_motor_is_one_line(capsys):
    assert main(["can", "check", "--yes", "--channel", chan(), "--set", "can.enable_timeout_s=0.1"]) == 1
    assert "no answer to a register read on 0x7FF" in capsys.readouterr().out
    assert main(["can", "check", "--yes", "--channel", chan(), "--set", "can.enable_timeout_s=0.1",
                 "--skip-registers"]) == 1
    assert "no answer to disable (FD) within 0.1 s" in capsys.readouterr().out


def test_bench_can_prints_figures(capsys):
    assert main(["bench", "can", "--interfaces", "virtual", "--n", "50", "--warmup", "10",
                 "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["cases"]
    assert {r["protocol"] for r in rows} == {"mit", "odrive"}
    assert all(r["n"] + r["late"] == 50 and r["n"] > 0 for r in rows)


@pytest.mark.parametrize("name", sorted(p.name for p in DEPLOY.glob("*-can-*.toml")
                                         if "-can-sim" not in p.name))
def test_example_configs_load_and_drive_a_simulated_motor(name):
    path = DEPLOY / name
    cfg = load_config(path, ['can.interface="virtual"', f'can.channel="{chan()}"',
                             "can.watchdog_timeout_s=0.2"])
    assert cfg.actuator.kind in ("mit", "odrive")
    from common.actuator import open_actuator
    from sim.drives.host import make_sim_can_motor
    with make_sim_can_motor(cfg.actuator.kind, cfg), open_actuator(cfg.actuator.kind, cfg,
                                                                    "master") as m:
        m.enable()
        m.command(1.0)
        assert not m.read().fault
