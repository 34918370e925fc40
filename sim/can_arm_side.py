"""One side of a teleoperation pair whose arm's simulated MIT drives share its process, on a
python-can `virtual` bus: `python -m sim.can_arm_side ROLE --config F [--set K=V ...] [teleop
ROLE options]`.

The side's configuration (with `actuator.kind = "mit"`, `joints = N`, `can.interface =
"virtual"`) names every joint's drive: one `SimMitBus` per bus serves the joints on it, each
drive built from its joint's configuration (id, profile, plant, wall or operator). Then `teleop
ROLE` runs with the same arguments in this process. A virtual bus hands frames between threads
without a socket, so an 8-joint arm's 16 frames per tick cost what their decoding costs, where
udp_multicast adds a send and receive system call and a msgpack round per frame (and hands every
side its own frames back): what lets an arm's pair run at its rate on a small shared machine.
The drives' process is the side's here; with udp_multicast they are another one
(`python -m sim.can_motor --motors N`)."""

from __future__ import annotations

import argparse
import sys

from common.config import joint_configs, load_config
from common.errors import TeleopError


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m sim.can_arm_side", add_help=False)
    p.add_argument("role", choices=("master", "slave"))
    p.add_argument("--config")
    p.add_argument("--set", action="append", default=[])
    args, _ = p.parse_known_args(argv)
    from common.cli.main import main as teleop_main
    from common.motors.arm import group_joints
    from sim.can_motor import SimMitBus
    hosts: list[SimMitBus] = []
    try:
        cfg = load_config(args.config, args.set)
        if cfg.can.interface != "virtual":
            raise TeleopError(f"can.interface = {cfg.can.interface!r}: sim.can_arm_side serves "
                              f"its drives on a 'virtual' bus only")
        jcs = joint_configs(cfg)
        for idx in group_joints([jc.can for jc in jcs]).values():
            hosts.append(SimMitBus([jcs[i] for i in idx]).start())
    except TeleopError as err:
        for h in hosts:
            h.stop()
        print(f"sim.can_arm_side: error: {err}", file=sys.stderr)
        return 2
    try:
        return teleop_main(argv)
    finally:
        for h in hosts:
            h.stop()


if __name__ == "__main__":
    sys.exit(main())
