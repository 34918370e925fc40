"""`teleop can disable`: send every configured drive its disable frames, from any shell.

Each joint of the config (`joints`, `[[joint]]`) gets its protocol's disable frames
(`Protocol.disable_frames`) `can.disable_repeats` times on its bus; `--all` first scans each bus
(`teleop can scan`'s way) and disables every drive that answers. A bus handle of its own: it
works while another process holds the bus (SocketCAN, python-can's virtual and udp_multicast
buses all let several processes open one), and a side running on that drive stops with one line
saying it was disabled from elsewhere. Exit 0 when every frame went out, 3 for a bus fault.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

from common.config import joint_configs
from common.motors import protocols
from common.motors.cli_common import add_bus_arguments, config_from, protocol_of
from common.motors.driver import bus_faults, bus_key, open_bus, to_message


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--all", action="store_true",
                   help="also every drive a scan of each bus finds (the scan's own options apply)")
    for spec in protocols.every():
        spec.scan_arguments(p)
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    spec = protocols.get(protocol_of(args, cfg))
    buses: dict[tuple[str, str], list] = {}
    for jc in joint_configs(cfg):
        buses.setdefault(bus_key(jc.can), []).append(jc.can)
    done: list[dict] = []
    for cans in buses.values():
        c = cans[0]
        bus = open_bus(c)
        try:
            with bus_faults(c, "sending the disable frames"):
                if args.all:
                    _, found = spec.scan(bus, dataclasses.replace(cfg, can=c), args)
                    have = {getattr(x, spec.id_key) for x in cans}
                    cans = cans + [dataclasses.replace(c, **{spec.id_key: f[spec.id_key]})
                                   for f in found if f[spec.id_key] not in have]
                for one in cans:
                    for _ in range(one.disable_repeats):
                        for f in spec.disable_frames(one):
                            bus.send(to_message(f))
                    done.append({"bus": f"{one.interface}:{one.channel}",
                                 spec.id_key: getattr(one, spec.id_key)})
        finally:
            bus.shutdown()
    if args.json:
        print(json.dumps({"protocol": spec.name, "disabled": done}))
    else:
        for d in done:
            print(f"disabled {spec.title} drive {spec.id_key} {d[spec.id_key]} on {d['bus']}")
    return 0
