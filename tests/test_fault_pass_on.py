"""Faults passed on (issue 12): a side whose motor faults announces it in its packets' flags and
exits 3; the other side stops at once on that flag, with the faulted side's reason, and exits 3
too. Real processes: two simulated CAN drives (`teleop can simulate`, the slave's with an
injected over-temperature), `teleop slave` and `teleop master` over Zenoh on loopback."""

from __future__ import annotations

import json
import subprocess
import time

import pytest

from common.log.mcaplog import read_log
from common.packet import (FAULT_DRIVE_ERROR, FAULT_INSTABILITY, FAULT_KINDS, FAULT_NO_REPLY,
                           FAULT_POSITION_LIMIT, FAULT_TEMPERATURE, FAULT_VELOCITY_LIMIT,
                           FLAG_FAULT, FLAG_STOPPING, fault_flags, fault_kind, tick_flags)
from common.runtime.faults import classify, own_reason
from sim.drives.pair import DRIVE_DRAIN_S, ROLE_CONFIGS, bus_sets, spawn, start_drive, \
    stop_process, unique_bus
from sim.commands.demo import teleop_argv
from transport.ports import free_port

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]


def test_fault_bits_round_trip_and_leave_the_other_bits_alone():
    for kind in FAULT_KINDS:
        f = fault_flags(kind) | FLAG_STOPPING | tick_flags(0xAB)
        assert fault_kind(f) == kind and f & FLAG_STOPPING and (f >> 24) == 0xAB
    assert fault_kind(FLAG_STOPPING | tick_flags(0xFF)) is None
    assert fault_kind(FLAG_FAULT) == 0


@pytest.mark.parametrize("reason,kind", [
    ("MIT 0x01: drive status 0xB (MOSFET over-temperature)", FAULT_TEMPERATURE),
    ("ODrive 3: temperature 101 °C above max_temperature_c 80 °C", FAULT_TEMPERATURE),
    ("MIT 0x01: 6 replies missed in a row (max_missed_replies 5, reply_timeout_s 0.005)",
     FAULT_NO_REPLY),
    ("MIT 0x01: position 91.000 deg outside the soft limits [-90, 90] deg", FAULT_POSITION_LIMIT),
    ("MIT 0x01: velocity 21.000 rad/s beyond max_velocity_rad_s 20", FAULT_VELOCITY_LIMIT),
    ("MIT 0x01: drive status 0xA (over-current)", FAULT_DRIVE_ERROR),
    ("slave: instability guard: the command oscillates", FAULT_INSTABILITY),
])
def test_a_drivers_reason_names_its_kind(reason, kind):
    assert classify(reason) == kind
    assert FAULT_KINDS[kind] in own_reason("slave", reason)


def last_enabled(trace) -> int:
    return int(read_log(trace).arrays("/drive/truth")["enabled"][-1])


def events(path, role):
    return read_log(path).arrays(f"/{role}/events")




def test_a_slave_motor_fault_stops_the_master_with_its_reason_and_both_exit_3(tmp_path, procs):
    protocol = "mit"
    group, port = unique_bus()
    sets = {r: bus_sets(r, group, port, protocol) for r in ("master", "slave")}
    fault = ['can.sim.fault="over_temperature"', "can.sim.fault_after_s=6"]
    traces = {r: tmp_path / f"{r}-drive.mcap" for r in sets}
    drives = [start_drive(r, protocol, sets[r] + (fault if r == "slave" else []), traces[r], 60,
                          procs, tmp_path / f"{r}-drive.txt") for r in ("slave", "master")]
    ep = f'"tcp/127.0.0.1:{free_port()}"'
    zen = {"master": f"zenoh.listen=[{ep}]", "slave": f"zenoh.connect=[{ep}]"}
    sides = {}
    for role in ("slave", "master"):
        argv = [*teleop_argv(), role, "--config", str(ROLE_CONFIGS[role]),
                *sum((["--set", s] for s in [*sets[role], zen[role], "runtime.duration_s=30"]), []),
                "--log", str(tmp_path / f"{role}.mcap"), "--summary", str(tmp_path / f"{role}.json")]
        err = open(tmp_path / f"{role}.txt", "w")
        sides[role] = spawn(argv, 60, procs, stdout=err, stderr=subprocess.STDOUT)
        err.close()
    rcs = {r: p.wait(timeout=60) for r, p in sides.items()}
    time.sleep(DRIVE_DRAIN_S)
    for d in drives:
        stop_process(d)
    out = {r: (tmp_path / f"{r}.txt").read_text() for r in rcs}
    assert rcs == {"master": 3, "slave": 3}, out
    summ = {r: json.loads((tmp_path / f"{r}.json").read_text()) for r in rcs}
    assert "slave: motor fault: over temperature" in summ["slave"]["fault"]
    assert summ["master"]["fault"].startswith("slave: motor fault: over temperature")
    assert summ["master"]["stop_reason"] == summ["master"]["fault"]
    for r in rcs:
        assert "teleop: slave: motor fault: over temperature" in out[r] and "Traceback" not in out[r]
        assert summ[r]["actuator"]["enabled"] is False
        assert last_enabled(traces[r]) == 0            # both drives got their disable frame
    ev = {r: events(tmp_path / f"{r}.mcap", r) for r in rcs}
    # the master stopped on the flag, not on the slave's silence: no "link lost" between the
    # slave's fault and the master's stop (a safe spell earlier, from a stalled VM, is no matter)
    t_fault = min(t for k, t in zip(ev["slave"]["kind"], ev["slave"]["log_time_ns"]) if k == "error")
    t_stop = max(t for k, t in zip(ev["master"]["kind"], ev["master"]["log_time_ns"]) if k == "stop")
    after = [str(k) for k, t in zip(ev["master"]["kind"], ev["master"]["log_time_ns"]) if t >= t_fault]
    assert "coupled" in [str(k) for k in ev["master"]["kind"]] and "safe" not in after, after
    # how long after the slave's fault the master ended (docs/safety.md quotes it)
    print(json.dumps({"master_stop_after_slave_fault_ms": (t_stop - t_fault) / 1e6}))


def test_the_announcement_passes_the_receivers_plausibility_bounds_after_a_divergence():
    """A fault found while the estimator diverged (a force estimate far beyond
    link.max_remote_force) is still announced: the receiver must not drop the flag with the
    values."""
    from common.config import load_config
    from common.errors import ActuatorError
    from common.packet import FLAG_FAULT, Packet
    from common.runtime.safe_stop import FaultStop
    from transport.link import remote_limits
    from transport.wire import plausible
    cfg = load_config(None, [])
    limits = remote_limits(cfg)
    wild = Packet(1.5, 5e4, 4e3)
    assert plausible(limits, wild, (1.4, 0), 1_000_000) != ""
    fs = FaultStop(cfg, "slave", ActuatorError("velocity 30 rad/s beyond max_velocity_rad_s 20"),
                   wild, 1.5)
    assert fs.flags & FLAG_FAULT and fault_kind(fs.flags) == FAULT_VELOCITY_LIMIT
    assert plausible(limits, fs.packet, (1.4, 0), 1_000_000) == ""
    assert fs.packet.x1 == wild.x1
