"""`teleop config show`: the whole resolved configuration as TOML."""

from __future__ import annotations

import argparse

from common.cli.helpers import add_config_arguments, resolve_config
from common.config import to_toml


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)


def run(args: argparse.Namespace) -> int:
    print(to_toml(resolve_config(args)), end="")
    return 0
