"""The link key: where it comes from, when a side may run without one, and `teleop keygen`.

The key authenticates every state message (`transport.wire`). It is read from the file named by
``link.key_file`` (hex text, readable only by its owner) or, when that is unset, from the
environment variable `KEY_ENV`. A side that can be reached from beyond loopback (`exposure`:
a non-loopback endpoint, multicast scouting, or a Zenoh config file that may open either) does
not start without a key unless ``link.allow_unauthenticated = true`` says so explicitly; it then
starts with a warning. Every error is one line naming what to fix.
"""

from __future__ import annotations

import argparse
import os
import re
import secrets
import stat
import sys
from pathlib import Path
from typing import Mapping

from common.config import Config, ZenohConfig
from common.errors import ConfigError

from transport import wire

KEY_ENV = "TELEOP_LINK_KEY"
KEY_BYTES = 32
_HEX = re.compile(r"[0-9a-fA-F]+")
_LOOPBACK = re.compile(r"(127\.\d+\.\d+\.\d+|localhost|\[::1\]|::1)")


def parse_key(text: str) -> bytes | None:
    """The key in `text` (hex digits, surrounding whitespace allowed), or None if it is not one."""
    t = text.strip()
    if not _HEX.fullmatch(t) or len(t) % 2:
        return None
    key = bytes.fromhex(t)
    return key if wire.KEY_MIN_BYTES <= len(key) <= wire.KEY_MAX_BYTES else None


_FORMAT = (f"{2 * wire.KEY_MIN_BYTES}-{2 * wire.KEY_MAX_BYTES} hex digits; make one with "
           "`teleop keygen --out FILE`")


def read_key_file(path: str) -> bytes:
    """The key in `path`; a ConfigError naming link.key_file if it is missing, open to others,
    or not a key."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError:
        raise ConfigError(f"config key 'link.key_file': file {path!r} not found; make one with "
                          f"`teleop keygen --out {path}` and copy it to the other side") from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"config key 'link.key_file': {path!r} is not a file")
    if st.st_mode & 0o077:
        raise ConfigError(f"config key 'link.key_file': {path!r} is accessible to others (mode "
                          f"{stat.S_IMODE(st.st_mode):04o}); run chmod 600 {path}")
    try:
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"config key 'link.key_file': cannot read {path!r}: {err}") from None
    key = parse_key(text)
    if key is None:
        raise ConfigError(f"config key 'link.key_file': {path!r} does not hold a link key "
                          f"({_FORMAT})")
    return key


def link_key(cfg: Config, env: Mapping[str, str] = os.environ) -> bytes | None:
    """The pair's key from link.key_file, else from $TELEOP_LINK_KEY; None if neither is set."""
    if cfg.link.key_file:
        return read_key_file(cfg.link.key_file)
    text = env.get(KEY_ENV, "")
    if not text:
        return None
    key = parse_key(text)
    if key is None:
        raise ConfigError(f"environment variable {KEY_ENV}: not a link key ({_FORMAT})")
    return key


def _host(endpoint: str) -> str:
    rest = endpoint.split("/", 1)[1].split("#", 1)[0].split("?", 1)[0]
    return rest.rsplit(":", 1)[0] if ":" in rest else rest


def exposure(z: ZenohConfig) -> str:
    """Why a Zenoh session with these settings can be reached from beyond this host ("" if
    it cannot)."""
    if z.config_file:
        return f"zenoh.config_file {z.config_file!r} may open any endpoint"
    for name in ("listen", "connect"):
        for ep in getattr(z, name):
            if ep.startswith("unixsock-stream/"):
                continue
            if not _LOOPBACK.fullmatch(_host(ep)):
                return f"zenoh.{name} endpoint {ep}"
    scouting = z.scouting
    if scouting == "auto":
        scouting = "off" if (z.listen or z.connect) else "on"
    if scouting == "on":
        return "multicast scouting is on"
    return ""


def link_security(cfg: Config, exposed: str, env: Mapping[str, str] = os.environ
                  ) -> tuple[bytes | None, list[str]]:
    """(key, warnings) of a side whose link is reachable as `exposed` says ("" = loopback or
    in-process). No key on an exposed link is a ConfigError unless link.allow_unauthenticated."""
    key = link_key(cfg, env)
    if key is not None or not exposed:
        return key, []
    if not cfg.link.allow_unauthenticated:
        raise ConfigError(f"config key 'link.key_file': no link key, and this side is reachable "
                          f"from beyond loopback ({exposed}); make a key with `teleop keygen "
                          f"--out FILE` and set link.key_file (or ${KEY_ENV}) on both sides, or "
                          f"set link.allow_unauthenticated = true")
    return None, [f"link unauthenticated (link.allow_unauthenticated = true) while reachable "
                  f"from beyond loopback ({exposed}): anyone who reaches it can move this motor"]


def new_key_text() -> str:
    return secrets.token_hex(KEY_BYTES) + "\n"


def write_key(path: str, force: bool = False) -> None:
    """A fresh key in `path`, created with mode 0600 (never readable by others, even briefly)."""
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise ConfigError(f"keygen --out: {path!r} exists; pass --force to replace it") from None
    except OSError as err:
        raise ConfigError(f"keygen --out: cannot create {path!r}: {err.strerror}") from None
    try:
        os.fchmod(fd, 0o600)            # an existing file replaced with --force keeps no old mode
        os.write(fd, new_key_text().encode("ascii"))
    finally:
        os.close(fd)


# -- `teleop keygen` -------------------------------------------------------------------------

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="FILE",
                   help="where to write the key (created with mode 0600); set link.key_file to it "
                        "on both sides")
    p.add_argument("--force", action="store_true", help="replace FILE if it exists")


def run(args: argparse.Namespace) -> int:
    write_key(args.out, args.force)
    print(f"keygen: wrote a {8 * KEY_BYTES}-bit link key to {args.out} (mode 0600); copy it to "
          f"the other side and set link.key_file on both", file=sys.stderr)
    return 0
