"""`teleop can set-id`: give one drive the ids teleop's config names and store them in the
drive (`Protocol.set_ids`; Damiao's ESC_ID and MST_ID over 0x7FF, saved to flash), one drive at
a time: a scan first, a refusal when two drives answer on one id (power one at a time), the
write, the save and a scan after, both scans shown.

On an arm, `--joint I` takes joint I's ids from the config (`[[joint]]`): power joint I's drive
alone, run the command, repeat for the next joint. Exit 0 when the ids are set (or were
already), 1 when a step failed (no drive answered, a read-back differed), 2 for a refusal or a
bad option, 3 for a bus fault. A protocol whose drives take no id over CAN says so in one line
(exit 2).
"""

from __future__ import annotations

import argparse

from common.config import joint_configs
from common.errors import ConfigError
from common.motors import protocols
from common.motors.cli_common import add_bus_arguments, config_from, protocol_of


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--joint", type=int,
                   help="on an arm: the joint whose ids (its [[joint]] entry) the drive gets")
    for spec in protocols.every():
        spec.scan_arguments(p)
        if spec.set_ids_arguments is not None:
            spec.set_ids_arguments(p)
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    spec = protocols.get(protocol_of(args, cfg))
    if spec.set_ids is None:
        raise ConfigError(f"teleop can set-id: {spec.title} drives: {spec.no_set_ids}")
    jcs = joint_configs(cfg)
    if args.joint is None:
        if len(jcs) > 1:
            raise ConfigError(f"an arm of {len(jcs)} joints: give --joint I (0..{len(jcs) - 1}) "
                              f"and power only that joint's drive")
        return spec.set_ids(args, jcs[0])
    if not 0 <= args.joint < len(jcs):
        raise ConfigError(f"--joint {args.joint}: the config has joints 0..{len(jcs) - 1}")
    return spec.set_ids(args, jcs[args.joint])
