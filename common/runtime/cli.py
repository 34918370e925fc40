"""Arguments and exit handling shared by `teleop master` and `teleop slave`."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any, Callable

from common.cli.helpers import add_config_arguments, jsonable, resolve_config
from common.config import Config
from common.control.role import Role
from common.errors import ConfigError
from common.runtime.console import STATUS_MODES
from common.runtime.faults import SideFault


def add_side_arguments(p: argparse.ArgumentParser, role: str) -> None:
    add_config_arguments(p)
    p.add_argument("--log", metavar="FILE.mcap", help="MCAP log path (default: runtime.log_dir/"
                                                      f"{role}-SESSION-TIME.mcap)")
    p.add_argument("--summary", metavar="FILE.json", help="also write the run summary as JSON here")
    p.add_argument("--status", choices=STATUS_MODES, default="auto",
                   help="one status line a second on stderr (phase, gain, remote sample age, "
                        "link loss, overruns, torque share of its limit, drive temperature): "
                        "auto on a terminal only (default; not under journald or a pipe), "
                        "always, never")
    p.add_argument("--quiet", action="store_true",
                   help="on stderr only warnings, safe-mode entries and the exit line: no other "
                        "events, no status line, no summary")
    p.add_argument("--live", metavar="[HOST:]PORT", help="serve a live Foxglove view of this "
                   "side on a WebSocket (loopback unless HOST is given; docs/foxglove.md)")
    p.add_argument("--live-forward", metavar="HOST:PORT", help=argparse.SUPPRESS)  # teleop demo --live


def live_endpoint(text: str, flag: str = "--live") -> tuple[str, int]:
    """(host, port) of `[HOST:]PORT`: loopback unless a host is given; port 0 = any free one."""
    host, _, port = text.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ConfigError(f"{flag} {text!r}: expected [HOST:]PORT with a port 0-65535, "
                          f"e.g. {flag} 8765 or {flag} 0.0.0.0:8765")
    return host, int(port)


SPELL_STARTS = ("safe", "peer restarted")     # event kinds that put a side in safe behaviour
SPELL_ENDS = ("ramp", "coupled", "stop")


def safe_spells(events: list[dict[str, Any]], end_s: float) -> list[tuple[float, float, str]]:
    """(start_s, duration_s, cause) of each spell in safe mode after the side first coupled,
    from its events (experiment time; a spell open at the end lasts until `end_s`)."""
    spells: list[tuple[float, float, str]] = []
    start, cause = None, ""
    for e in events:
        t = e["t_s"]
        if t is None or (isinstance(t, float) and math.isnan(t)):
            continue
        if e["kind"] in SPELL_STARTS and start is None:
            cause = e["kind"]
            if e["kind"] == "safe":
                cause = e["detail"].split(":")[0] + (" (rejected)" if "rejected" in e["detail"] else "")
            start = t
        elif e["kind"] in SPELL_ENDS and start is not None:
            spells.append((start, max(0.0, t - start), cause))
            start = None
    if start is not None:
        spells.append((start, max(0.0, end_s - start), cause))
    return spells


def link_line(summary: dict[str, Any]) -> str:
    """What happened to the link, in one line: safe-mode spells and rejections by kind."""
    spells = safe_spells(summary.get("events", []), summary.get("experiment_s", 0.0))
    causes: dict[str, int] = {}
    for _, _, c in spells:
        causes[c] = causes.get(c, 0) + 1
    text = (f"safe mode {len(spells)} times, {sum(d for _, d, _ in spells):.3f} s"
            + (f" ({', '.join(f'{c} {n}' for c, n in causes.items())})" if causes else ""))
    link = summary.get("link") or {}
    rej = {k: v for k, v in link.get("rejections", {}).items() if v}
    text += "; rejected " + (", ".join(f"{k} {v}" for k, v in rej.items()) if rej else "none")
    if link.get("peer_restarts"):
        text += f"; peer restarted {link['peer_restarts']} times"
    if link and not link.get("authenticated", True):
        text += "; unauthenticated"
    return text


def run_side_cli(role: Role, args: argparse.Namespace, open_link: Callable[[Config, str], Any],
                 open_streams: Callable[[Config, str], list] | None = None) -> int:
    """Run `role`'s side from its command line; `open_link(cfg, role_name)` opens its link,
    `open_streams(cfg, role_name)` its live streams (`common.runtime.stream`)."""
    from common.runtime.shell import run_side
    from common.runtime.signals import StopFlag, install_signal_handlers
    cfg = resolve_config(args)
    stop = StopFlag()
    install_signal_handlers(stop)
    summary = run_side(role, cfg, open_link, log_file=args.log, stop=stop, quiet=args.quiet,
                       status=args.status, open_streams=open_streams)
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
        print(f"{role.name}: link: {link_line(summary)}", file=sys.stderr)
    if summary.get("fault"):
        # after the summary is written: the exit code says motor fault (common.cli.main)
        raise SideFault(summary["fault"])
    return 0
