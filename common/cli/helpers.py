"""Arguments and output helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Iterable

from common.config import Config, load_layers
from common.errors import ConfigError


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    """`--config FILE` (repeatable: later files win key by key) and `--set KEY=VALUE`
    (repeatable, applied after every file). The one config parser of every subcommand."""
    p.add_argument("--config", metavar="FILE.toml", action="append", default=[],
                   help="configuration file (TOML); repeatable, a later file wins key by key, "
                        "e.g. --config deploy/master.toml --config deploy/master-can-dm4310.toml; "
                        "a directory: its *.toml files in name order")
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="overrides",
                   help="override one config key after all files, e.g. env.stiffness=2000 "
                        "(repeatable)")


def config_files(args: argparse.Namespace) -> list[str]:
    """The --config files in order (a Namespace built by hand may hold one path or None); a
    directory stands for its *.toml files in name order (a drop-in directory such as
    /etc/teleop/master.d: 10-network.toml, 20-motor.toml, 30-identified.toml)."""
    files = getattr(args, "config", None)
    if files is None:
        return []
    out: list[str] = []
    for f in [files] if isinstance(files, (str, Path)) else files:
        if Path(f).is_dir():
            found = sorted(Path(f).glob("*.toml"))
            if not found:
                raise ConfigError(f"--config {f}: a directory without *.toml files; put the "
                                  f"network, motor and identified files there (deploy/README.md)")
            out += [str(x) for x in found]
        else:
            out.append(str(f))
    return out


def resolve_layers(args: argparse.Namespace, extra: Iterable[str] = (),
                   after: Iterable[str] = ()) -> tuple[Config, dict[str, str]]:
    """The configuration of `args` and where each value came from (`common.config.load_layers`).
    `extra` overrides go before the user's --set (defaults a command chooses), `after` ones after
    it (dedicated options such as --channel, which name one key and so win)."""
    return load_layers(config_files(args), [*extra, *args.overrides, *after])


def resolve_config(args: argparse.Namespace, extra: Iterable[str] = (),
                   after: Iterable[str] = ()) -> Config:
    return resolve_layers(args, extra, after)[0]


def jsonable(obj: Any) -> Any:
    """Plain JSON values: floats that are not finite become null."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if hasattr(obj, "item"):
        return jsonable(obj.item())
    return obj


def print_json(obj: Any) -> None:
    print(json.dumps(jsonable(obj), indent=2))


def out_dir(path: str | None) -> Path | None:
    if not path:
        return None
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


def fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float):
        if v == 0.0:
            return "0"
        a = abs(v)
        return f"{v:.4g}" if 1e-3 <= a < 1e5 else f"{v:.3e}"
    return str(v)


def table(rows: list[list[Any]], header: list[str]) -> str:
    cells = [[fmt(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h)
              for i, h in enumerate(header)]
    line = lambda r: "  ".join(c.rjust(w) if i else c.ljust(w)  # noqa: E731
                               for i, (c, w) in enumerate(zip(r, widths)))
    return "\n".join([line(header), line(["-" * w for w in widths]), *map(line, cells)])


class Progress:
    """A progress line on stderr: redrawn in place on a terminal, every 10 % otherwise."""

    def __init__(self, label: str, enabled: bool = True, min_interval_s: float = 0.5):
        self.label = label
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.t0 = time.monotonic()
        self.last = 0.0
        self.last_decile = -1
        self.min_interval_s = min_interval_s

    def __call__(self, done: float, total: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        frac = done / total if total else 1.0
        if self.tty:
            if now - self.last < self.min_interval_s and done < total:
                return
        else:
            decile = int(frac * 10)
            if decile == self.last_decile:
                return
            self.last_decile = decile
        self.last = now
        el = now - self.t0
        eta = el / frac - el if frac > 0 else float("nan")
        text = (f"{self.label}: {100 * frac:5.1f} %  {el:5.1f} s elapsed"
                + (f", ~{eta:.0f} s left" if frac < 1 and math.isfinite(eta) else ""))
        sys.stderr.write(f"\r{text}   " if self.tty else text + "\n")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\n")
            sys.stderr.flush()
