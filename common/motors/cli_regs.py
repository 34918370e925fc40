"""`teleop can regs`: a drive's registers beside what teleop's config needs (`Protocol.regs`:
Damiao's over 0x7FF, `common.motors.protocols.mit.registers`). Nothing is written unless
`--write` is given; then the drive is disabled first and each register that differs is written
(to RAM: a power cycle restores the flash values) with one line saying so, and all are read back.
`--save` then stores them to flash, only when a value changed (flash wears) and the drive reads
disabled, and says so.
"""

from __future__ import annotations

import argparse

from common.errors import ConfigError
from common.motors import protocols
from common.motors.cli_common import add_bus_arguments, config_from, protocol_of


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--write", action="store_true",
                   help="write teleop's value to each register that differs (RAM; the drive "
                        "is disabled first)")
    p.add_argument("--save", action="store_true",
                   help="with --write: then store them to flash (so they survive a power "
                        "cycle), only when a value changed and the drive reads disabled")
    p.add_argument("--wait-s", type=float, default=0.05, help="wait for each register reply")
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    spec = protocols.get(protocol_of(args, cfg))
    if spec.regs is None:
        raise ConfigError(f"teleop can regs: protocol {spec.name!r} has no registers to read "
                          f"(Damiao's MIT drives have, over 0x7FF)")
    if args.wait_s <= 0:
        raise ConfigError(f"--wait-s {args.wait_s}: must be > 0")
    if args.save and not args.write:
        raise ConfigError("--save stores what --write wrote: give both")
    return spec.regs(args, cfg)
