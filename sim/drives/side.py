"""One side of a teleoperation pair whose simulated drives share its process: `python -m
sim.drives.side ROLE --config F [--set K=V ...] [--drive-set K=V ...] [--drive-trace FILE.mcap]
[teleop ROLE options]`.

The side's configuration names its drives and their bus: `can.interface = "teleop_sim"`
(`sim.drives.teleop_sim`: each frame answered in the side's own thread as it is sent) or `"virtual"`
(python-can's, the drives served by a thread of their own). One joint: one
simulated drive of `actuator.kind` (its protocol's), built from the same configuration plus the
`--drive-set` overrides (the drive's own keys: `can.sim.wall`, `can.sim.operator`, …), whose
true state `--drive-trace` records (kept in memory, written when the drive stops: a chunk written
from the drive's thread would hold the side's interpreter for milliseconds). An arm
(`joints = N`): one `SimBus` per bus serves the joints on it, each drive built from its joint's configuration (id, profile, plant, wall or operator). Then `teleop
ROLE` runs with the remaining arguments in this process.

A virtual bus hands frames between threads without a socket (a teleop_sim bus does not even
hand them over), so a drive's frames cost what their decoding costs, where udp_multicast adds a
send and receive system call and a msgpack round per frame, and a process of its own for the
drives: on a 2-core host the two sides and a drives' process at 1 kHz need more than the two
cores (docs/results.md). With udp_multicast the drives are another process (`teleop can
simulate`, `python -m sim.drives.pair`)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from common.config import joint_configs, load_config
from common.errors import TeleopError


def start_drives(cfg: Any, drive_sets: list[str], config: list[str], sets: list[str],
                 trace: str | None) -> list[Any]:
    """The side's simulated drives, serving when this returns: on a `teleop_sim` bus
    (`sim.drives.teleop_sim`, answered in the side's own thread) or on a `virtual` bus (a thread of
    their own)."""
    from common.motors.driver import bus_key
    from sim.drives import teleop_sim as sim_bus
    from sim.drives.host import SimBus, make_sim_can_motor
    kind = cfg.can.interface
    if kind not in ("virtual", sim_bus.INTERFACE):
        raise TeleopError(f"can.interface = {kind!r}: sim.drives.side serves its drives on a "
                          f"'{sim_bus.INTERFACE}' or a 'virtual' bus only")
    sync = kind == sim_bus.INTERFACE

    def wire() -> Any:          # a drive's own bus: none on teleop_sim, its own virtual one else
        return sim_bus.Unwired() if sync else None

    if cfg.joints == 1:
        drives = [(cfg.can.channel, make_sim_can_motor(
            cfg.actuator.kind, load_config(config, [*sets, *drive_sets]), wire()))]
        if trace:
            drives[0][1].trace(trace, buffered=True)
    else:
        if trace or drive_sets:
            raise TeleopError("sim.drives.side: --drive-trace and --drive-set are for one joint; "
                              "an arm's drives take their keys from its joints' configuration")
        buses: dict[tuple[str, str], list[Any]] = {}
        for jc in joint_configs(cfg):
            buses.setdefault(bus_key(jc.can), []).append(jc)
        drives = [(ch, SimBus(cfg.actuator.kind, jcs, wire())) for (_, ch), jcs in buses.items()]
    for channel, d in drives:
        if sync:
            sim_bus.register(channel, d)
        else:
            d.start()
    return [d for _, d in drives]


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m sim.drives.side", add_help=False)
    p.add_argument("role", choices=("master", "slave"))
    p.add_argument("--config", action="append", default=[])
    p.add_argument("--set", action="append", default=[])
    args, _ = p.parse_known_args(argv)
    own = argparse.ArgumentParser(add_help=False)
    own.add_argument("--drive-set", action="append", default=[])
    own.add_argument("--drive-trace")
    mine, teleop_args = own.parse_known_args(argv)
    from common.cli.main import main as teleop_main
    drives: list[Any] = []
    try:
        cfg = load_config(args.config, args.set)
        drives = start_drives(cfg, mine.drive_set, args.config, args.set, mine.drive_trace)
    except TeleopError as err:
        for d in drives:
            d.stop()
        print(f"sim.drives.side: error: {err}", file=sys.stderr)
        return 2
    try:
        return teleop_main(teleop_args)
    finally:
        for d in drives:
            d.stop()


if __name__ == "__main__":
    sys.exit(main())
