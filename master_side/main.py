"""`teleop master`: the master process (the operator's side): its role, over Zenoh."""

from __future__ import annotations

import argparse

from common.runtime.cli import add_side_arguments, run_side_cli
from master_side.role import MASTER
from transport.link import open_link
from transport.streams import stream_opener


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_side_arguments(p, MASTER.name)


def run(args: argparse.Namespace) -> int:
    return run_side_cli(MASTER, args, lambda cfg, role: open_link("zenoh", cfg, role),
                        stream_opener(args))
