"""The safe stop's hold (common/control/stop_hold.py, runtime.stop_hold_s): a joint under a
constant gravity-like load (`plant.load`) held before the disable moves less than
`runtime.stop_max_drop_deg`, where the same joint left unpowered for that time falls further;
and two real processes report their hold in the summary."""

from __future__ import annotations

import json

import pytest

from common.config import load_config
from common.control.stop_hold import hold_drop, hold_params
from common.runtime.pacer import Pacer
from common.runtime.safe_stop import hold_before_disable
from sim.batch.actuator import SimActuator

from runtime_support import Sides, free_port

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]
LOADED = ["plant.load=-0.5", "runtime.stop_hold_s=0.3", "runtime.stop_max_drop_deg=2"]


def test_a_held_loaded_joint_moves_less_than_the_bound_and_an_unpowered_one_falls():
    cfg = load_config(None, LOADED)
    rt = cfg.runtime
    with SimActuator(cfg, "slave") as act:
        act.enable()
        pacer = Pacer(rt.period_s, rt.spin_us, rt.align_ticks, rt.spin_adaptive)
        pacer.start()
        hold = hold_before_disable(cfg, act, pacer)
    assert hold["held"] and hold["s"] == pytest.approx(rt.stop_hold_s)
    assert 0.0 < hold["max_drop_deg"] <= rt.stop_max_drop_deg
    with SimActuator(cfg, "slave") as act:       # the disable at once: no torque for that time
        act.enable()
        hp = hold_params(cfg, act.read().position)
        act.disable()
        for _ in range(hp.ticks):
            act.command(0.0)
        fell = hold_drop(hp, act.read().position)
    assert fell > rt.stop_max_drop_deg, fell


def test_both_processes_hold_before_they_disable(tmp_path):
    sides = Sides(tmp_path)
    try:
        ep = f'"tcp/127.0.0.1:{free_port()}"'
        common = ["link.session=hold-test", "runtime.duration_s=1", "runtime.wait_for_peer_s=20",
                  *LOADED]
        sides.start("master", *common, f"zenoh.listen=[{ep}]")
        sides.start("slave", *common, f"zenoh.connect=[{ep}]")
        rcs = {r: sides.wait(r, 60) for r in ("master", "slave")}
    finally:
        sides.cleanup()
    assert rcs == {"master": 0, "slave": 0}, [sides.stderr(r)[-800:] for r in rcs]
    for r in rcs:
        s = json.loads((tmp_path / f"{r}-summary.json").read_text())
        assert s["stop_hold"]["held"] and s["stop_hold"]["s"] == pytest.approx(0.3), s["stop_hold"]
        assert s["actuator_disabled"]
