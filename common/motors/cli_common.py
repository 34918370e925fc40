"""Arguments the `teleop can …` and `teleop bench can` commands share: config files, overrides,
bus. The config options are `common.cli.helpers.add_config_arguments`, as for every command."""

from __future__ import annotations

import argparse
import sys

from common.cli.helpers import add_config_arguments, resolve_config
from common.config import Config
from common.errors import ConfigError
from common.motors import protocols


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("--interface", help="python-can interface (can.interface)")
    p.add_argument("--channel", help="python-can channel (can.channel)")
    p.add_argument("--bus-option", action="append", default=[], metavar="KEY=VALUE",
                   help="extra python-can Bus argument, repeatable (can.bus_options)")
    p.add_argument("--protocol", choices=protocols.names(),
                   help=f"protocol (default: actuator.kind, or {protocols.DEFAULT})")
    p.add_argument("--profile", help="MIT model profile (can.profile)")


def config_from(args: argparse.Namespace, extra: list[str] = ()) -> Config:
    """Files, then `extra`, then --set, then the dedicated bus options (they win)."""
    after = []
    for key, val in (("interface", args.interface), ("channel", args.channel),
                     ("profile", args.profile)):
        if val is not None:
            after.append(f'can.{key}="{val}"')
    if args.bus_option:
        after.append("can.bus_options=[" + ", ".join(f'"{o}"' for o in args.bus_option) + "]")
    return resolve_config(args, extra, after)


def protocol_of(args: argparse.Namespace, cfg: Config) -> str:
    """--protocol, else actuator.kind when it is one, else the registry's default."""
    if args.protocol:
        return args.protocol
    return cfg.actuator.kind if cfg.actuator.kind in protocols.PROTOCOLS else protocols.DEFAULT


def motor_text(spec: protocols.Protocol, c) -> str:
    """The drive a command acts on, for its messages: "MIT motor motor_id 1 on can0:…"."""
    return (f"{spec.title} motor {spec.id_key} {getattr(c, spec.id_key)} on "
            f"{c.interface}:{c.channel}")


def add_confirm_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--yes", action="store_true",
                   help="start the motion without asking for Enter first")


def confirm_motion(args: argparse.Namespace, what: str) -> None:
    """Before a command's first motion, with nothing enabled yet: say on stderr what will move
    and wait for Enter on stdin (`--yes`: start at once). No line to read (no terminal, a closed
    pipe) is a ConfigError: nothing moved."""
    if args.yes:
        return
    print(f"{what}. Clear the joint; press Enter to start (Ctrl-C quits)", file=sys.stderr,
          flush=True)
    try:
        line = sys.stdin.readline()
    except (OSError, ValueError):          # no stdin at all (closed, or captured)
        line = ""
    if not line:
        raise ConfigError("no Enter on stdin (closed, or not a terminal): nothing moved; give "
                          "--yes to start without asking")
