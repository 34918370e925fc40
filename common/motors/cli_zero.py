"""`teleop can zero`: make the joint's present position its zero.

A drive whose protocol sets a zero (MIT: the zero-position frame FE, read back to 0 within the
position field's resolution; `Protocol.zero`) gets it written. Whether the firmware keeps that
zero over a power cycle is the firmware's business (Damiao keeps it; check with `teleop can scan`
after one). A protocol that cannot (ODrive), or `--software`: nothing is written to the drive;
the command prints the `can.zero_offset_deg` that makes the present position read 0 in teleop's
config, to paste into the motor's file.

Before anything is sent, the drive's registers are read and compared with the config (where it
can be read: `Protocol.check_registers`); a mismatch is one line, exit 2.

Put the joint where its zero belongs first (the master: the operator's rest pose; the slave: the
same pose, so a wall at env.wall_position is that far from it), and keep it still.
"""

from __future__ import annotations

import argparse
import json
import sys

from common.errors import ConfigError
from common.motors import protocols
from common.motors.cli_common import add_bus_arguments, config_from, protocol_of
from common.motors.driver import bus_faults, check_registers, open_bus


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--software", action="store_true",
                   help="write nothing to the drive: print the can.zero_offset_deg to use")
    p.add_argument("--wait-s", type=float, default=0.05, help="wait for each reply")
    p.add_argument("--json", action="store_true")


def _warn(kind: str, detail: str) -> None:
    if kind == "warning":
        print(f"teleop can zero: warning: {detail}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    proto = protocol_of(args, cfg)
    spec = protocols.get(proto)
    c = cfg.can
    if args.wait_s <= 0:
        raise ConfigError(f"--wait-s {args.wait_s}: must be > 0")
    report: dict = {"protocol": proto, "bus": f"{c.interface}:{c.channel}"}
    # a drive whose ranges differ from the config's would read back a zero scaled wrong:
    # ConfigError (exit 2) before any frame but the reads
    check_registers(spec, cfg, "can zero", _warn)
    bus = open_bus(c)
    try:
        with bus_faults(c, "zeroing"):
            pos, got = spec.zero(bus, cfg, args.wait_s, not args.software)
    finally:
        bus.shutdown()
    report.update(got)
    if "after_rad" not in report:               # nothing written: the config's offset instead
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
