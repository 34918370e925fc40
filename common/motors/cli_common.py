"""Arguments the `teleop can …` and `teleop bench can` commands share: config file, overrides, bus."""

from __future__ import annotations

import argparse

from common.config import Config, load_config


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML configuration file (its [can] section is used)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override, repeatable (e.g. can.motor_id=2)")
    p.add_argument("--interface", help="python-can interface (can.interface)")
    p.add_argument("--channel", help="python-can channel (can.channel)")
    p.add_argument("--bus-option", action="append", default=[], metavar="KEY=VALUE",
                   help="extra python-can Bus argument, repeatable (can.bus_options)")
    p.add_argument("--protocol", choices=("mit", "odrive"),
                   help="protocol (default: actuator.kind, or mit)")
    p.add_argument("--profile", help="MIT model profile (can.profile)")


def config_from(args: argparse.Namespace, extra: list[str] = ()) -> Config:
    sets = list(args.set)
    for key, val in (("interface", args.interface), ("channel", args.channel),
                     ("profile", args.profile)):
        if val is not None:
            sets.append(f'can.{key}="{val}"')
    if args.bus_option:
        sets.append("can.bus_options=[" + ", ".join(f'"{o}"' for o in args.bus_option) + "]")
    return load_config(args.config, sets + list(extra))


def protocol_of(args: argparse.Namespace, cfg: Config) -> str:
    if args.protocol:
        return args.protocol
    return cfg.actuator.kind if cfg.actuator.kind in ("mit", "odrive") else "mit"
