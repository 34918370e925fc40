"""The start handshake: a side turns its actuator on only once its peer has proven itself.

Until then the side sends hellos (messages with no state) and waits for a message of the
peer's role under the pair's key that echoes this process's epoch, drawn at this start: the
peer holds the key and runs now, since no recording can echo an epoch that did not exist when
it was made. The motor stays as it was before the process started (unpowered, the bus not even
opened: docs/safety.md, "Start"). Waiting ends with one of:

- the peer authenticated: the caller opens and enables its actuator;
- a refusal the link names (messages failing the MAC under this key, a refused TLS handshake,
  another wire version or joint count): a one-line `ConfigError`, exit 2;
- nobody within ``runtime.wait_for_peer_s``: `LinkTimeout`, exit 2, as a side that never
  hears its peer;
- a stop signal: the side ends, having sent nothing to its motor.

The link is known by its interface only: ``handshake()`` (one step: take what arrived, send a
hello, say whether the peer is authenticated) and ``refusal(waited_s)``.
"""

from __future__ import annotations

import time
from typing import Any

from common.config import Config
from common.errors import ConfigError, LinkTimeout

HELLO_PERIOD_S = 0.01      # a peer waiting in its loop answers at once; two hellos pair two waiters


def endpoints(cfg: Config) -> str:
    z = cfg.zenoh
    return f"listen {list(z.listen)}, connect {list(z.connect)}"


def waiting_detail(cfg: Config) -> str:
    """What the "waiting" event says: whom the side waits for, where, and how long at most."""
    z = cfg.zenoh
    where = "; ".join([*(f"listening on {ep}" for ep in z.listen),
                       *(f"connecting to {ep}" for ep in z.connect)]) or f"scouting {z.scouting}"
    return (f"for the other side (session {cfg.link.session!r}), {where}; at most "
            f"runtime.wait_for_peer_s = {cfg.runtime.wait_for_peer_s:g} s")


def peer_not_heard(role: str, cfg: Config) -> LinkTimeout:
    """The error of a side that heard nobody within runtime.wait_for_peer_s."""
    c, rt = cfg, cfg.runtime
    return LinkTimeout(
        f"{role}: the other side (session {c.link.session!r}) was not heard within "
        f"runtime.wait_for_peer_s = {rt.wait_for_peer_s} s; check that it runs and the "
        f"zenoh endpoints ({endpoints(c)})")


def await_peer(role: str, cfg: Config, link: Any, stop: Any,
               period_s: float = HELLO_PERIOD_S) -> float | None:
    """Send hellos until the peer is authenticated; the seconds it took, or None if `stop` was
    set first. Raises ConfigError for a refusal the link names, LinkTimeout after
    runtime.wait_for_peer_s. Bounded by that wait."""
    wait_s = cfg.runtime.wait_for_peer_s
    t0 = time.monotonic()
    while True:
        if link.handshake():
            return time.monotonic() - t0
        if stop:
            return None
        waited = time.monotonic() - t0
        if why := link.refusal(waited):
            raise ConfigError(f"{role}: {why}")
        if waited >= wait_s:
            raise peer_not_heard(role, cfg)
        time.sleep(period_s)
