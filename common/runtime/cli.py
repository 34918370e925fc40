"""Arguments and exit handling shared by `teleop master` and `teleop slave`."""

from __future__ import annotations

import argparse
import json
import sys

from typing import Any, Callable

from common.cli.helpers import add_config_arguments, jsonable, resolve_config
from common.config import Config
from common.control.role import Role


def add_side_arguments(p: argparse.ArgumentParser, role: str) -> None:
    add_config_arguments(p)
    p.add_argument("--log", metavar="FILE.mcap", help="MCAP log path (default: runtime.log_dir/"
                                                      f"{role}-SESSION-TIME.mcap)")
    p.add_argument("--summary", metavar="FILE.json", help="also write the run summary as JSON here")
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")


def run_side_cli(role: Role, args: argparse.Namespace, open_link: Callable[[Config, str], Any]
                 ) -> int:
    """Run `role`'s side from its command line; `open_link(cfg, role_name)` opens its link."""
    from common.runtime.shell import run_side
    from common.runtime.signals import StopFlag, install_signal_handlers
    cfg = resolve_config(args)
    stop = StopFlag()
    install_signal_handlers(stop)
    summary = run_side(role, cfg, open_link, log_file=args.log, stop=stop, quiet=args.quiet)
    if args.summary:
        with open(args.summary, "w") as f:
            json.dump(jsonable(summary), f, indent=2)
    if not args.quiet:
        lp = summary["loop"]
        j = lp["period_jitter_us"]
        print(f"{role.name}: stopped ({summary.get('stop_reason', '?')}) after "
              f"{summary.get('experiment_s', 0):.2f} s of experiment; period jitter p50/p99/max "
              f"{j['p50']:.0f}/{j['p99']:.0f}/{j['max']:.0f} µs, {lp['overruns']} overruns; "
              f"log {summary['log']}", file=sys.stderr)
    return 0
