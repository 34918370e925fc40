"""A side's joint states as a ROS 2 topic, in the formats rmw_zenoh writes (docs/ros2.md).

`JointStatePublisher` is a stream of `common.runtime.stream` (the tap's thread, never the
loop's). On a Zenoh session of its own it declares what a ROS 2 node with one publisher
declares under rmw_zenoh_cpp for Jazzy (0.2.x, from 0.2.4 on, whose source files are named here):

- liveliness tokens (`rmw_zenoh_cpp/src/detail/liveliness_utils.cpp`, `Entity::Entity`): the
  node ``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>`` and the publisher
  ``@ros2_lv/<domain>/<zid>/<nid>/<id>/MP/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>``,
  each part's ``/`` mangled to ``%`` (`mangle_name`), the QoS as `qos_to_keyexpr` writes it
  against rmw_zenoh's defaults (`qos.cpp`: reliable, volatile, keep last 42, infinite times);
- the topic's key expression (`TopicInfo::TopicInfo`): ``<domain>/<topic without its leading
  slash>/<type>/<hash>``, the type as rosidl's DDS name (`type_support_common.cpp`:
  ``sensor_msgs::msg::dds_::JointState_``), the hash the type's RIHS01 hash for Jazzy;
- each message's attachment (`attachment_helpers.cpp`, `AttachmentData::serialize_to_zbytes`,
  with zenoh-ext's serializer): sequence number (int64 LE, from 1), source timestamp (int64 LE,
  ns since the epoch), the publisher's GID as a sequence (LEB128 length 16, then its bytes); the
  GID is the XXH3-128 of the publisher's liveliness key expression, low half first
  (`Entity::Entity`, `simplified_xxhash3.cpp`);
- the payload: CDR, little endian with its encapsulation header (pycdr2).

Units (SI), through each joint's config as `teleop export lerobot` converts them: rad = deg /
`can.position_deg_per_rad` (position `x1`, velocity `x2` per second), N·m = force unit ×
`can.torque_nm_per_unit` (effort: the estimated external force `u_f`).
"""

# no `from __future__ import annotations`: pycdr2 reads the message fields' annotations as types
import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import xxhash
import zenoh
from pycdr2 import IdlStruct
from pycdr2.types import float64, int32, sequence, uint32

from common.config import Config, joint_configs
from common.errors import ConfigError, LinkError
from common.runtime.stream import decimation

RMW_ZENOH = "rmw_zenoh_cpp 0.2.x (ROS 2 Jazzy), 0.2.4 or later"
ADMIN_SPACE = "@ros2_lv"
TYPE_NAME = "sensor_msgs::msg::dds_::JointState_"
# REP-2011's RIHS01 hash of sensor_msgs/msg/JointState in Jazzy (rosidl's generated
# joint_state__description.c; tests/test_ros2.py recomputes it with rosbags' Jazzy type store)
TYPE_HASH = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
DEPTH = 10               # keep last 10, as a ROS 2 node's default publisher QoS
QOS_KEYEXPR = f"::,{DEPTH}:,:,:,,"    # reliable, volatile, keep last: rmw_zenoh's defaults left out
ENCLAVE = "/"            # rcl's default enclave
NODE_ID, PUBLISHER_ID = 0, 1     # a context's entity counter: the node first, then its publisher


@dataclass
class Time(IdlStruct, typename="builtin_interfaces/msg/Time"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs/msg/Header"):
    stamp: Time
    frame_id: str


@dataclass
class JointState(IdlStruct, typename="sensor_msgs/msg/JointState"):
    header: Header
    name: sequence[str]
    position: sequence[float64]
    velocity: sequence[float64]
    effort: sequence[float64]


def mangle(name: str) -> str:
    return name.replace("/", "%")


def strip_slashes(name: str) -> str:
    """One leading and one trailing slash off, as rmw_zenoh's `strip_slashes`."""
    return name[1 if name.startswith("/") else 0:len(name) - (1 if name.endswith("/") else 0)]


def names(cfg: Config, role: str) -> tuple[str, str, str]:
    """(namespace, node, topic) of a side, checked as ROS 2 names (a one-line error each)."""
    r = cfg.ros2
    ns = r.namespace or "/"
    node = r.node or f"teleop_{role}"
    topic = r.topic or f"/{role}/joint_states"
    if not topic.startswith("/"):
        topic = ns.rstrip("/") + "/" + topic
    for key, v, ok in (("ros2.namespace", ns, ns.startswith("/")),
                       ("ros2.node", node, "/" not in node),
                       ("ros2.topic", topic, "//" not in topic and not topic.endswith("/"))):
        if not ok or not all(c.isalnum() or c in "_/" for c in v):
            raise ConfigError(f"config key {key!r}: {v!r} is not a ROS 2 name (letters, digits, "
                              f"'_' and '/'; a namespace starts with '/', a node name has none)")
    return ns, node, topic


def node_token(domain: int, zid: str, ns: str, node: str) -> str:
    return "/".join((ADMIN_SPACE, str(domain), zid, str(NODE_ID), str(NODE_ID), "NN",
                     mangle(ENCLAVE), mangle(ns), mangle(node)))


def publisher_token(domain: int, zid: str, ns: str, node: str, topic: str) -> str:
    return "/".join((ADMIN_SPACE, str(domain), zid, str(NODE_ID), str(PUBLISHER_ID), "MP",
                     mangle(ENCLAVE), mangle(ns), mangle(node), mangle(topic), mangle(TYPE_NAME),
                     mangle(TYPE_HASH), QOS_KEYEXPR))


def topic_keyexpr(domain: int, topic: str) -> str:
    return f"{domain}/{strip_slashes(topic)}/{TYPE_NAME}/{TYPE_HASH}"


def gid(token: str) -> bytes:
    """The entity's GID: XXH3-128 of its liveliness key expression, the low 64 bits first (both
    halves little endian, as rmw_zenoh's memcpy of them on the hosts ROS 2 runs on)."""
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


def attachment(seq: int, stamp_ns: int, source_gid: bytes) -> bytes:
    return (seq.to_bytes(8, "little", signed=True) + stamp_ns.to_bytes(8, "little", signed=True)
            + bytes([len(source_gid)]) + source_gid)


def session_config(cfg: Config) -> zenoh.Config:
    """The ROS 2 session's Zenoh configuration: the [zenoh] section's transport and TLS files
    with [ros2]'s mode and endpoints, no access control (that is the link's)."""
    from transport.zenoh_link import zenoh_config
    r = cfg.ros2
    z = dataclasses.replace(cfg.zenoh, mode=r.mode, listen=list(r.listen),
                            connect=list(r.connect), config_file="", tls_peer_common_name="",
                            lowlatency=False)
    return zenoh_config(z)


class JointStatePublisher:
    """`sensor_msgs/msg/JointState` of a side's ticks (a `common.runtime.stream` stream)."""

    name = "ros2"

    def __init__(self, cfg: Config, role: str):
        r = cfg.ros2
        self.every = decimation(r.rate_hz, cfg.runtime.period_s)
        self.joints = cfg.joints
        self.ns, self.node, self.topic = names(cfg, role)
        jn = list(r.joint_names) or [f"joint{i}" for i in range(cfg.joints)]
        if len(jn) != cfg.joints:
            raise ConfigError(f"config key 'ros2.joint_names': {len(jn)} names for joints = "
                              f"{cfg.joints}; give one per joint or none")
        self.joint_names = jn
        jc = joint_configs(cfg)
        self.rad_per_deg = np.array([1.0 / j.can.position_deg_per_rad for j in jc])
        self.nm_per_unit = np.array([j.can.torque_nm_per_unit for j in jc])
        self.domain = r.domain_id
        self.key = topic_keyexpr(self.domain, self.topic)
        self.seq = 0
        self.sent = self.errors = 0
        self._tokens: list[Any] = []
        self._pub = None
        try:
            self.session = zenoh.open(session_config(cfg))
        except zenoh.ZError as err:
            raise LinkError(f"ros2: cannot open the ROS 2 Zenoh session ({r.mode}, connect "
                            f"{r.connect}, listen {r.listen}): {' '.join(str(err).split())}") from err
        try:
            zid = str(self.session.info.zid())
            self.node_token = node_token(self.domain, zid, self.ns, self.node)
            self.token = publisher_token(self.domain, zid, self.ns, self.node, self.topic)
            self.gid = gid(self.token)
            live = self.session.liveliness()
            self._tokens = [live.declare_token(self.node_token), live.declare_token(self.token)]
            self._pub = self.session.declare_publisher(
                self.key, congestion_control=zenoh.CongestionControl.DROP)
        except zenoh.ZError as err:
            self.close()
            raise LinkError(f"ros2: cannot declare the ROS 2 publisher on {self.key!r}: "
                            f"{' '.join(str(err).split())}") from err

    def message(self, t_ns: int, rec: Any) -> bytes:
        """The tick `rec` of log time `t_ns` (wall clock, the header's stamp) as CDR bytes."""
        x = np.atleast_1d(np.asarray(rec.x1, dtype=float)) * self.rad_per_deg
        v = np.atleast_1d(np.asarray(rec.x2, dtype=float)) * self.rad_per_deg
        f = np.atleast_1d(np.asarray(rec.u_f, dtype=float)) * self.nm_per_unit
        msg = JointState(Header(Time(t_ns // 1_000_000_000, t_ns % 1_000_000_000), ""),
                         self.joint_names, x.tolist(), v.tolist(), f.tolist())
        return msg.serialize()

    def tick(self, t_ns: int, rec: Any) -> None:
        payload = self.message(t_ns, rec)
        self.seq += 1
        try:
            self._pub.put(payload, attachment=attachment(self.seq, time.time_ns(), self.gid))
            self.sent += 1
        except zenoh.ZError:
            self.errors += 1

    def event(self, t_ns: int, kind: str, detail: str, t_s: float) -> None:
        pass

    def stats(self, topic: str, schema: str, t_ns: int, rec: dict) -> None:
        pass

    def summary(self) -> dict[str, Any]:
        return {"topic": self.topic, "key": self.key, "every": self.every, "sent": self.sent,
                "errors": self.errors}

    def close(self) -> None:
        for ent in (self._pub, *self._tokens):
            if ent is not None:
                try:
                    ent.undeclare()
                except zenoh.ZError:
                    pass
        self._pub, self._tokens = None, []
        session, self.session = getattr(self, "session", None), None
        if session is not None:
            session.close()
