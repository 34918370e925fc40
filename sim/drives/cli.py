"""`teleop can simulate`: simulated CAN drives on a python-can bus, as a process of their own
(for a pair of teleoperation processes over udp_multicast), e.g.

    teleop can simulate --interface udp_multicast --channel 239.74.163.2 \\
        --protocol mit --profile dm-j4310 --motor-id 1 --duration-s 60

It prints one line ``ready`` when it listens, and ends by itself after --duration-s (or at
SIGTERM/SIGINT) with ``done received=N replies=M``. `--motors N` serves N drives with
consecutive ids on the one bus from one thread (`sim.drives.host.SimBus`).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from common.cli.helpers import add_config_arguments, resolve_config
from common.config import Config
from common.errors import ConfigError
from common.motors import protocols
from common.runtime.signals import StopFlag, install_signal_handlers

from sim.drives.host import FAULTS, SimBus, make_sim_can_motor

STOP_POLL_S = 0.05      # the main thread checks for a stop signal this often


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("--protocol", choices=protocols.names(), default=protocols.DEFAULT)
    p.add_argument("--interface", help="python-can interface (can.interface)")
    p.add_argument("--channel", help="python-can channel (can.channel)")
    p.add_argument("--bus-option", action="append", default=[], metavar="KEY=VALUE",
                   help="extra python-can Bus argument, e.g. port=43113")
    p.add_argument("--profile", help="MIT model profile (can.profile)")
    p.add_argument("--motor-id", type=int, help="can.motor_id")
    p.add_argument("--reply-id", type=int, help="can.reply_id")
    p.add_argument("--node-id", type=int, help="can.node_id")
    p.add_argument("--fault", choices=FAULTS, help="can.sim.fault")
    p.add_argument("--fault-after-s", type=float, help="can.sim.fault_after_s")
    p.add_argument("--latency-s", type=float, help="reply latency (can.sim.reply_latency_s)")
    p.add_argument("--timeout-s", type=float, help="drive watchdog (can.sim.timeout_s)")
    p.add_argument("--wall", action="store_true", help="the env wall acts on the plant")
    p.add_argument("--operator", action="store_true",
                   help="the operator model pushes the plant (clock from the first enable)")
    p.add_argument("--trace", metavar="FILE.mcap",
                   help="record the true state and force on /drive/truth")
    p.add_argument("--motors", type=int, default=1,
                   help="serve this many drives on the bus, ids (can.motor_id or can.node_id, "
                        "the protocol's) the configured one, +1, … (one thread for all)")
    p.add_argument("--fd", action="store_true", help="CAN FD frames (can.fd)")
    p.add_argument("--duration-s", type=float, default=30.0, help="end by itself after this")


def config_from_args(args: argparse.Namespace) -> Config:
    sets = []
    pairs = [("interface", args.interface), ("channel", args.channel), ("profile", args.profile),
             ("motor_id", args.motor_id), ("reply_id", args.reply_id), ("node_id", args.node_id),
             ("sim.fault", args.fault), ("sim.fault_after_s", args.fault_after_s),
             ("sim.reply_latency_s", args.latency_s), ("sim.timeout_s", args.timeout_s)]
    for key, val in pairs:
        if val is not None:
            sets.append(f'can.{key}="{val}"' if isinstance(val, str) else f"can.{key}={val}")
    if args.bus_option:
        sets.append("can.bus_options=[" + ", ".join(f'"{o}"' for o in args.bus_option) + "]")
    if args.wall:
        sets.append("can.sim.wall=true")
    if args.operator:
        sets.append("can.sim.operator=true")
    if args.fd:
        sets.append("can.fd=true")
    return resolve_config(args, (), sets)


def stop_on_signals() -> StopFlag:
    """A stop flag SIGTERM/SIGINT set, which the main thread polls (no escalation: a drive has
    nothing to unwind but its thread)."""
    stop = StopFlag()
    install_signal_handlers(stop, escalate=False)
    return stop


def serve(stopping: StopFlag, duration_s: float) -> None:
    """Print ``ready``, then return after `duration_s` or at a stop signal."""
    print("ready", flush=True)
    end = time.monotonic() + duration_s
    while not stopping and time.monotonic() < end:
        time.sleep(min(STOP_POLL_S, max(0.0, end - time.monotonic())))


def run(args: argparse.Namespace) -> int:
    stopping = stop_on_signals()
    cfg = config_from_args(args)
    if args.motors > 1:
        return serve_bus(args, cfg, stopping)
    motor = make_sim_can_motor(args.protocol, cfg)
    if args.trace:
        motor.trace(args.trace)
    with motor:
        serve(stopping, args.duration_s)
    print(f"done received={motor.received} replies={motor.replies}", flush=True)
    return 0


def serve_bus(args: argparse.Namespace, cfg: Config, stopping: StopFlag) -> int:
    """--motors N: N drives with consecutive ids on one bus, one `SimBus`."""
    if args.trace:
        raise ConfigError("--motors > 1 serves its drives without --trace")
    key = protocols.get(args.protocol).id_key
    first = getattr(cfg.can, key)
    cfgs = [dataclasses.replace(cfg, can=dataclasses.replace(cfg.can, **{key: first + i}))
            for i in range(args.motors)]
    host = SimBus(args.protocol, cfgs)
    with host.start():
        serve(stopping, args.duration_s)
    print(f"done received={host.received} replies={host.replies}", flush=True)
    return 0
