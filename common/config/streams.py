"""`[live]` and `[ros2]`: the live streams beside the loop, the Foxglove view (`--live`) and a
ROS 2 topic (docs/foxglove.md, docs/ros2.md); what `common/runtime/stream.py` and
`transport/ros2.py` read."""

from __future__ import annotations

from dataclasses import dataclass

from common.config.fields import fld


@dataclass(frozen=True)
class LiveConfig:
    """The live Foxglove view of a side (`teleop master/slave/demo --live [HOST:]PORT`)."""
    rate_hz: float = fld(100.0, "the tick channel streamed at most this often (every n-th tick, "
                         "n = round(1 / (rate_hz · runtime.period_s)))", lo=0.0, lo_open=True)
    queue: int = fld(1024, "records the streaming queue holds between the loop and its thread "
                     "(the Foxglove view and the ROS 2 topic); when full, the oldest is dropped "
                     "and counted", lo=16)


@dataclass(frozen=True)
class Ros2Config:
    """`sensor_msgs/msg/JointState` on a ROS 2 graph over rmw_zenoh, from a Zenoh session of its
    own (its TLS files are the [zenoh] section's)."""
    enabled: bool = fld(False, "publish this side's joint states as a ROS 2 topic")
    rate_hz: float = fld(100.0, "messages per second at most (every n-th tick)", lo=0.0,
                         lo_open=True)
    domain_id: int = fld(0, "ROS_DOMAIN_ID of the ROS 2 graph", lo=0, hi=232)
    namespace: str = fld("/", "the node's namespace")
    node: str = fld("", "the node's name (\"\" = teleop_<role>)")
    topic: str = fld("", "the topic (\"\" = /<role>/joint_states)")
    joint_names: list[str] = fld([], "a name per joint (empty = joint0, joint1, ...)")
    mode: str = fld("peer", "mode of the ROS 2 Zenoh session", choices=("peer", "client"))
    connect: list[str] = fld(["tcp/127.0.0.1:7447"], "endpoints the ROS 2 session connects to: "
                             "the ROS 2 host's Zenoh router (rmw_zenohd listens on 7447)")
    listen: list[str] = fld([], "endpoints the ROS 2 session listens on (e.g. for a router "
                            "that connects here)")
