"""Which live streams a side opens: the Foxglove view (`--live`, `--live-forward`) and the ROS 2
topic (`ros2.enabled`); `common.runtime.stream` feeds them off the loop's thread."""

from __future__ import annotations

import argparse
from typing import Any, Callable

from common.config import Config
from common.runtime.cli import live_endpoint


def open_streams(cfg: Config, role: str, live: str | None = None,
                 forward: str | None = None) -> list[Any]:
    """The streams of one side; on an error, those opened so far are closed again."""
    streams: list[Any] = []
    try:
        if live or forward:
            from transport.live import Forward, FoxgloveServer, LiveView
            out = (Forward(*live_endpoint(forward, "--live-forward")) if forward
                   else FoxgloveServer(*live_endpoint(live), f"teleop {role}"))
            streams.append(LiveView(cfg, role, out))
        if cfg.ros2.enabled:
            from transport.ros2 import JointStatePublisher
            streams.append(JointStatePublisher(cfg, role))
    except BaseException:
        for s in streams:
            s.close()
        raise
    return streams


def stream_opener(args: argparse.Namespace) -> Callable[[Config, str], list[Any]]:
    """`open_streams` with a side's command-line flags."""
    return lambda cfg, role: open_streams(cfg, role, getattr(args, "live", None),
                                          getattr(args, "live_forward", None))
