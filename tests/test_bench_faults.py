"""`teleop bench faults` (docs/safety.md's figures): each fault stops the motor, for the reason
the driver gives, on the shipped files' limits. The times are the bench's to print; a test
judges only that each stop came, and why (a stall of the host cannot change that)."""

from __future__ import annotations

import json

import pytest

from common.cli.main import main

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]

SAME = {"bus errors": "bus errors (max_bus_errors 10)", "host loop stalls": "no command for",
        "host killed": "the drive disabled itself"}
REASONS = {
    "mit": {"replies stop": "replies missed in a row",
            "disabled from elsewhere": "drive reports disabled", **SAME},
    "odrive": {"replies stop": "no encoder estimate",
               "disabled from elsewhere": "axis left closed-loop control", **SAME},
}


def test_each_fault_stops_the_motor_for_its_reason(capsys):
    assert main(["bench", "faults", "--runs", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    for proto, want in REASONS.items():
        got = res["protocols"][proto]
        assert got["file"].endswith(f"-can-{'dm4310' if proto == 'mit' else 'odrive'}.toml")
        for fault, reason in want.items():
            e = got[fault]
            who = "drive" if fault == "host killed" else "host"
            assert e[who]["n"] == 1 and e[who]["median_ms"] > 0, (proto, fault, e)
            assert reason in e["reason"], (proto, fault, e)


def test_bad_options_are_one_line(capsys):
    assert main(["bench", "faults", "--protocols", "cubemars"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--protocols 'cubemars'" in err[0]
