"""Local ports for the processes a test, a bench or the demo starts on this machine."""

from __future__ import annotations

import socket


def free_port() -> int:
    """A TCP/UDP port free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
