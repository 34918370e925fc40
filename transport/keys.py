"""Zenoh key expressions of the project, built here and nowhere else.

Each side publishes its state on ``teleop/<session>/<role>/state`` and subscribes to the other
role's key, so several master/slave pairs share one Zenoh network without crosstalk as long as
their ``link.session`` names differ (the wire format's session id guards against the rest).
"""

from __future__ import annotations

from common.config import SESSION_RE
from common.errors import ConfigError

PREFIX = "teleop"
ROLES = ("master", "slave")
_PEER = {"master": "slave", "slave": "master"}
RECEIVES = {"master": "s2m", "slave": "m2s"}      # the link direction each role receives on


def check_role(role: str) -> str:
    """`role` if it is master or slave; a ConfigError naming it otherwise."""
    if role not in _PEER:
        raise ConfigError(f"link role {role!r} is not one of {', '.join(ROLES)}")
    return role


def peer_role(role: str) -> str:
    """The other side's role."""
    return _PEER[check_role(role)]


def state_key(session: str, role: str) -> str:
    """The key on which `role` of pair `session` publishes its state."""
    if not SESSION_RE.fullmatch(session):
        raise ConfigError(f"link session {session!r} is not a session name "
                          f"(1-64 letters, digits, '-', '_' or '.')")
    return f"{PREFIX}/{session}/{check_role(role)}/state"
