"""`teleop can zero`: make the joint's present position its zero.

MIT drives: the drive is disabled (FD), then sent the zero-position frame (FE, CAN.md §1.5),
and read back with a harmless request; the new position must read 0 (within the position
field's resolution). Whether the firmware keeps that zero over a power cycle is the firmware's
business (Damiao keeps it; check with `teleop can scan` after one). ODrive, or `--software`:
nothing is written to the drive; the command prints the `can.zero_offset_deg` that makes the
present position read 0 in teleop's config, to paste into the motor's file.

Put the joint where its zero belongs first (the master: the operator's rest pose; the slave: the
same pose, so a wall at env.wall_position is that far from it), and keep it still.
"""

from __future__ import annotations

import argparse
import json
import time

from common.errors import ActuatorError, ConfigError
from common.motors import mit, odrive as od
from common.motors.cli_common import add_bus_arguments, config_from, protocol_of
from common.motors.cli_scan import harmless_request, mit_request
from common.motors.driver import mit_profile, mit_reply_id, open_bus, to_message


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--software", action="store_true",
                   help="write nothing to the drive: print the can.zero_offset_deg to use")
    p.add_argument("--wait-s", type=float, default=0.05, help="wait for each reply")
    p.add_argument("--json", action="store_true")


def _mit_position(bus, prof, mid, reply_id, wait_s) -> float:
    got = mit_request(bus, prof, mid, reply_id, harmless_request(prof, mid), wait_s)
    if got is None:
        raise ActuatorError(f"motor id 0x{mid:02X}: no reply on 0x{reply_id:X} within {wait_s} s "
                            f"(check power, ids, can.reply_id and can.profile)")
    return got[1].p


def _odrive_position(bus, node: int, wait_s: float) -> float:
    bus.send(to_message(od.request(node, od.Cmd.GET_ENCODER_ESTIMATES)))
    end = time.perf_counter() + wait_s
    while (left := end - time.perf_counter()) > 0:
        m = bus.recv(timeout=left)
        if m is None or m.is_error_frame or m.is_remote_frame or len(m.data) < 8:
            continue
        n, cmd = od.split_id(m.arbitration_id)
        if n == node and cmd == od.Cmd.GET_ENCODER_ESTIMATES:
            return od.decode_encoder_estimates(bytes(m.data))[0] * 2 * 3.141592653589793
    raise ActuatorError(f"odrive node {node}: no Encoder_Estimates within {wait_s} s")


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    proto = protocol_of(args, cfg)
    c = cfg.can
    if args.wait_s <= 0:
        raise ConfigError(f"--wait-s {args.wait_s}: must be > 0")
    report: dict = {"protocol": proto, "bus": f"{c.interface}:{c.channel}"}
    bus = open_bus(c)
    try:
        if proto == "mit":
            prof = mit_profile(c)
            mid, rid = c.motor_id, mit_reply_id(c, prof)
            before = _mit_position(bus, prof, mid, rid, args.wait_s)
            report["before_rad"] = round(before, 5)
            if not args.software:
                bus.send(to_message(mit.special_frame(prof, mid, mit.DISABLE)))
                time.sleep(args.wait_s)
                bus.send(to_message(mit.special_frame(prof, mid, mit.ZERO_POSITION)))
                time.sleep(args.wait_s)
                after = _mit_position(bus, prof, mid, rid, args.wait_s)
                report["after_rad"] = round(after, 5)
                step = mit.lsb(-prof.limits.p_max, prof.limits.p_max, mit.P_BITS)
                report["ok"] = abs(after) <= 2 * step
                report["wrote"] = "zero-position frame (FE) to the drive"
            pos = before
        else:
            pos = _odrive_position(bus, c.node_id, max(args.wait_s, 0.05))
            report["before_rad"] = round(pos, 5)
    finally:
        bus.shutdown()
    if proto == "odrive" or args.software:
        report["zero_offset_deg"] = c.direction * pos * c.position_deg_per_rad
        report["ok"] = True
    if args.json:
        print(json.dumps(report))
    elif "zero_offset_deg" in report:
        print(f"# teleop can zero --software: the present position ({pos:.5f} rad at the drive) "
              f"reads 0 with\n[can]\nzero_offset_deg = {report['zero_offset_deg']:.6g}")
    else:
        print(f"zero of motor 0x{c.motor_id:02X}: {'OK' if report['ok'] else 'FAILED'}: wrote the "
              f"zero-position frame (FE); position {report['before_rad']} rad → "
              f"{report['after_rad']} rad")
        if c.zero_offset_deg:
            print(f"  note: can.zero_offset_deg = {c.zero_offset_deg:g} still shifts it; set it to "
                  f"0 for the drive's zero to be teleop's")
    return 0 if report["ok"] else 1
