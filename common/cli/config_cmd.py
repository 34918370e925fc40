"""`teleop config show`: the whole resolved configuration as TOML, each value with where it
came from (default, a file, or --set)."""

from __future__ import annotations

import argparse

from common.cli.helpers import add_config_arguments, print_json, resolve_layers
from common.config import to_dict, to_toml


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("--json", action="store_true",
                   help="print {key: {\"value\": …, \"source\": …}} instead of TOML")


def _flat(d: dict, prefix: str = "") -> dict:
    out: dict = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        out.update(_flat(v, key) if isinstance(v, dict) else {key: v})
    return out


def run(args: argparse.Namespace) -> int:
    cfg, sources = resolve_layers(args)
    if args.json:
        print_json({k: {"value": v, "source": sources[k]} for k, v in _flat(to_dict(cfg)).items()})
    else:
        print(to_toml(cfg, sources), end="")
    return 0
