"""`teleop can scan`: which motors answer on a CAN bus, each protocol's way (`Protocol.scan`):
MIT asks each id in a range with a harmless request, ODrive listens for heartbeats. Exit 0 when
one answered, 1 when none did, 2 for a bad option, 3 for a bus fault (one line, what to do)."""

from __future__ import annotations

import argparse
import json

from common.motors import protocols
from common.motors.cli_common import add_bus_arguments, config_from, protocol_of
from common.motors.driver import bus_faults, open_bus


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    for spec in protocols.every():
        spec.scan_arguments(p)
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    proto = protocol_of(args, cfg)
    spec = protocols.get(proto)
    bus = open_bus(cfg.can)
    try:
        with bus_faults(cfg.can, "the scan"):
            what, found = spec.scan(bus, cfg, args)
    finally:
        bus.shutdown()
    where = f"{cfg.can.interface}:{cfg.can.channel}"
    if args.json:
        print(json.dumps({"bus": where, "protocol": proto, "profile": cfg.can.profile,
                          "found": found}))
    else:
        print(f"scan of {where}, {what}: {len(found)} found")
        if not found:
            print("  none answered: check power, wiring, termination, the bitrate and the ids "
                  "(`teleop can regs` shows a Damiao's)")
        for f in found:
            print("  " + "  ".join(f"{k}={v}" for k, v in f.items()))
    return 0 if found else 1
