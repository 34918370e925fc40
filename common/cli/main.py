"""`teleop`: the command line. Subcommands are chosen by name from a table and imported lazily.

Each subcommand module exposes ``add_arguments(parser)`` and ``run(args) -> int``. A user
mistake (a bad config value, a missing file) is one line on stderr and exit code 2, never a
traceback. Exit codes (the `EXIT_*` constants, README): 0 done (also after Ctrl-C/SIGTERM in `master` and
`slave`, which stop cleanly), 2 a user mistake or another error, 3 a motor fault or safety stop on
either side (`ActuatorError`), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from common.errors import ActuatorError, TeleopError

EXIT_ERROR = 2            # a bad config, a missing file or peer, a failed link
EXIT_MOTOR_FAULT = 3      # a motor fault or a safety stop, this side's or the other side's
EXIT_INTERRUPTED = 130

# "name" or "group name" -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("sim.commands.run", "one run of the reference experiment in the in-process simulator"),
    "compare": ("sim.commands.compare", "the four estimators side by side on the paper's experiment"),
    "sweep": ("sim.commands.sweep", "a grid over config keys, run as one vectorised batch"),
    "config show": ("common.cli.config_cmd", "the whole resolved configuration as TOML"),
    "bench sim": ("sim.bench.sim", "cost of an estimator step and simulator throughput"),
    "bench side": ("sim.bench.side", "cost of a whole side tick (link, log, plant): two "
                   "processes over Zenoh beside a bare loop's floor, or one thread beside the "
                   "side step alone"),
    "bench link": ("sim.bench.link", "round-trip time over Zenoh against a UDP baseline"),
    "bench log": ("sim.bench.log", "what a tick record costs the log: encoding, each chunk "
                  "compression, and the writer thread at the loop's pace"),
    "bench frozen-peer": ("sim.bench.frozen", "how long a publish blocks once the other side "
                          "freezes (SIGSTOP), per Zenoh transport"),
    "keygen": ("transport.auth", "a fresh link key for a master/slave pair (a file, mode 0600)"),
    "master": ("master_side.main", "run the master process"),
    "slave": ("slave_side.main", "run the slave process"),
    "demo": ("sim.commands.demo", "master and slave as two processes over Zenoh, then a summary"),
    "log info": ("common.log.cli", "summarise an MCAP log"),
    "log replay": ("sim.logs.replay", "re-run a two-process run from its logs in one process, on its "
                   "own timing"),
    "export lerobot": ("sim.logs.lerobot", "sessions' master and slave logs as a LeRobot "
                       "dataset (v3.0 layout, SI units; docs/datasets.md)"),
    "plot": ("sim.commands.plot", "draw the paper's panels from one or both MCAP logs"),
    "can scan": ("common.motors.cli_scan", "which motors answer on a CAN bus"),
    "can check": ("common.motors.cli_check", "registers, direction (--expect), a bounded torque "
                  "ramp, brake, disable, report"),
    "can identify": ("common.motors.cli_identify", "excite one motor within bounds, fit inertia, "
                     "viscous and Coulomb friction, print a TOML fragment"),
    "can zero": ("common.motors.cli_zero", "make the joint's present position its zero"),
    "can regs": ("common.motors.cli_regs", "a Damiao drive's registers beside teleop's config "
                 "(--write to write them)"),
    "can set-id": ("common.motors.cli_set_id", "give one drive the config's ids (Damiao ESC_ID, "
                   "MST_ID) and save them, one drive at a time, with a scan before and after"),
    "can disable": ("common.motors.cli_disable", "send every configured drive its disable frames "
                    "(--all: every drive a scan finds), from any shell"),
    "can simulate": ("sim.drives.cli", "simulated CAN drives on a bus, as a process of their own "
                     "(for a pair over udp_multicast)"),
    "bench can": ("sim.bench.can_cycle", "CAN cycle time command → reply with a simulated drive"),
    "bench can-arm": ("sim.bench.can_arm", "an arm's CAN cycle: N simulated drives on one bus, "
                      "paced, the share of ticks with every reply in"),
    "bench joint": ("sim.bench.joint", "one side step of an N-joint arm over numpy beside N "
                    "single-joint steps on floats"),
    "study delay": ("sim.studies.delay", "every delay mode over a delay × wall-stiffness grid, "
                    "one markdown row per run"),
    "study floor": ("sim.studies.estimate_floor", "oracle runs bounding ASMADO's lead over DOB "
                    "on a quantised sensor"),
    "study noise": ("sim.studies.noise_budget", "one run's sliding-mode force value, term by "
                    "term: RMS and total variation"),
    "study arm": ("sim.studies.arm", "the 7-DOF arm's load-handling cases beside independent "
                  "joints"),
    "study arm-gravity": ("sim.studies.arm_gravity", "the config's reference arm on independent "
                          "joints and on the URDF arm with gravity"),
    "bench faults": ("sim.bench.faults", "how long each CAN fault (replies stop, bus errors, a "
                     "disable from elsewhere, the host stopping) takes to stop the motor"),
}

def _spec(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="teleop",
        description="Force-feedback bilateral teleoperation with ASMADO force observers.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    groups: dict[str, argparse._SubParsersAction] = {}
    for name, (module, help_) in COMMANDS.items():
        if not _spec(module):
            continue
        mod = importlib.import_module(module)
        if " " in name:
            group, leaf = name.split(" ", 1)
            if group not in groups:
                leaves = [n.split(" ", 1)[1] for n in COMMANDS if n.startswith(group + " ")]
                gp = sub.add_parser(group, help=f"{group} {'|'.join(leaves)}: see teleop {group} -h")
                groups[group] = gp.add_subparsers(dest="subcommand", metavar="SUBCOMMAND")
                gp.set_defaults(_group_parser=gp)
            p = groups[group].add_parser(leaf, help=help_, description=help_)
        else:
            p = sub.add_parser(name, help=help_, description=help_)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "_run"):
        if hasattr(args, "_group_parser"):
            args._group_parser.print_help()
        else:
            parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except ActuatorError as err:
        worded = getattr(err, "worded", False)      # a side's fault says "motor fault" itself
        what = getattr(err, "what", "motor fault")  # or "bus fault" (`BusError`)
        print(f"teleop: {'' if worded else what + ': '}{err}", file=sys.stderr)
        return EXIT_MOTOR_FAULT
    except TeleopError as err:
        print(f"teleop: error: {err}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("teleop: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
