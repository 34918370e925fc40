"""`teleop master`: the master process (the operator's side)."""

from __future__ import annotations

import argparse

from common.runtime.cli import add_side_arguments, run_side_cli


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_side_arguments(p, "master")


def run(args: argparse.Namespace) -> int:
    return run_side_cli("master", args)
