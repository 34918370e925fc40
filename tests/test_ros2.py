"""A real pair with `ros2.enabled = true` publishes `sensor_msgs/msg/JointState` to a real Zenoh
session of this test in rmw_zenoh's formats for ROS 2 Jazzy. The expectations are written here
from rmw_zenoh_cpp's source (jazzy, 0.2.x), not taken from transport/ros2.py:

- rmw_zenoh_cpp/src/detail/liveliness_utils.cpp: `TopicInfo::TopicInfo` (the key expression
  `<domain>/<name without its leading slash>/<type>/<type hash>`), `Entity::Entity` (the token
  `@ros2_lv/<domain>/<zid>/<nid>/<id>/<entity>/<enclave>/<namespace>/<node>[/<topic>/<type>/
  <hash>/<qos>]`, `/` mangled to `%`; the GID, XXH3-128 of the token, low 64 bits first),
  `qos_to_keyexpr` (a value equal to rmw_zenoh's default left empty; qos.cpp: depth 42);
- rmw_zenoh_cpp/src/detail/attachment_helpers.cpp: `serialize_to_zbytes`, zenoh-ext's serializer
  of (int64 sequence number, int64 source timestamp, std::array<uint8_t, 16> GID): 8 + 8 bytes
  little endian, a LEB128 length, the 16 bytes;
- type_support_common.cpp: the type's DDS name `sensor_msgs::msg::dds_::JointState_`.

The payload is decoded by rosbags' CDR deserializer with its ROS 2 Jazzy type store, which also
computes the type's RIHS01 hash: an implementation independent of the publisher's (pycdr2)."""

from __future__ import annotations

import json
import math
import subprocess
import time

import pytest
import xxhash
import zenoh
from rosbags.typesys import Stores, get_typestore

from common.log.mcaplog import read_log
from conftest import teleop_cmd
from runtime_support import Sides, free_port
from tolerance import assert_ulps_close

pytestmark = [pytest.mark.system, pytest.mark.timeout(150)]

ROLES = ("master", "slave")
EVERY = 10                        # ros2.rate_hz = 100 at the 1 kHz loop
DDS_TYPE = "sensor_msgs::msg::dds_::JointState_"
NM_PER_UNIT = 0.1                 # can.torque_nm_per_unit's default
DEG_PER_RAD = 180.0 / math.pi     # can.position_deg_per_rad's
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture(scope="module")
def published(tmp_path_factory):
    """A 1-s pair whose ROS 2 sessions connect to a Zenoh session here that listens on a free
    loopback port and subscribes to the domain's data and liveliness key spaces."""
    tmp = tmp_path_factory.mktemp("ros2")
    zport = free_port()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{zport}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    samples, tokens = [], []
    sub = session.declare_subscriber("0/**", lambda s: samples.append(
        (str(s.key_expr), s.payload.to_bytes(),
         s.attachment.to_bytes() if s.attachment is not None else b"")))
    lsub = session.liveliness().declare_subscriber("@ros2_lv/**", lambda s: tokens.append(
        (str(s.key_expr), s.kind)))
    peers: set[str] = set()
    sides = Sides(tmp)
    ep = f'"tcp/127.0.0.1:{free_port()}"'
    common = ["link.session=ros2-test", "runtime.duration_s=1", "runtime.wait_for_peer_s=30",
              "ros2.enabled=true", f'ros2.connect=["tcp/127.0.0.1:{zport}"]',
              "operator.kind=constant", "operator.start_s=0.1"]    # the arm moves within the second
    try:
        sides.start("master", *common, f"zenoh.listen=[{ep}]")
        sides.start("slave", *common, f"zenoh.connect=[{ep}]")
        for _ in range(300):          # while both run: the zids of the sessions connected here
            peers |= {str(z) for z in session.info.peers_zid()}
            if len(peers) >= 2 or any(p.poll() is not None for p in sides.procs.values()):
                break
            time.sleep(0.1)
        codes = {r: sides.wait(r, 90) for r in ROLES}
        time.sleep(0.3)               # the tokens' deletions reach this session
    finally:
        sides.cleanup()
        sub.undeclare()
        lsub.undeclare()
        session.close()
    assert codes == {"master": 0, "slave": 0}, sides.stderr("master")[-800:]
    return {"samples": list(samples), "tokens": list(tokens), "peers": peers,
            "logs": {r: read_log(sides.log(r)) for r in ROLES},
            "summaries": {r: json.loads((tmp / f"{r}-summary.json").read_text()) for r in ROLES}}


def expected_key(role: str) -> str:
    return f"0/{role}/joint_states/{DDS_TYPE}/{TYPESTORE.hash_rihs01('sensor_msgs/msg/JointState')}"


def test_the_type_hash_is_jazzys():
    assert TYPESTORE.hash_rihs01("sensor_msgs/msg/JointState") == (
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e")


def test_each_side_publishes_on_its_topics_key_expression(published):
    keys = {k for k, _, _ in published["samples"]}
    assert keys == {expected_key(r) for r in ROLES}


def tokens_of(published, role: str) -> dict[str, list[str]]:
    """The entity string (NN, MP) -> the parts of the side's token, as `Entity::make` splits it."""
    out = {}
    for key, kind in published["tokens"]:
        parts = key.split("/")
        if kind == zenoh.SampleKind.PUT and parts[8] == f"teleop_{role}":
            out[parts[5]] = parts
    return out


@pytest.mark.parametrize("role", ROLES)
def test_the_liveliness_tokens_are_a_node_and_its_publisher(published, role):
    t = tokens_of(published, role)
    assert set(t) == {"NN", "MP"}
    node, pub = t["NN"], t["MP"]
    # AdminSpace, DomainId, Zid, Nid, Id, EntityStr, Enclave, Namespace, NodeName
    assert len(node) == 9 and node[:2] == ["@ros2_lv", "0"] and node[3] == node[4]
    assert node[2] in published["peers"]            # the zid of the side's own session
    assert node[6:] == ["%", "%", f"teleop_{role}"]  # enclave "/", namespace "/" mangled
    # ... then TopicName, TopicType, TopicTypeHash, TopicQoS
    assert len(pub) == 13 and pub[:3] == node[:3] and pub[3] == node[3] and pub[4] != node[4]
    assert pub[6:9] == node[6:9]
    assert pub[9:12] == [f"%{role}%joint_states", DDS_TYPE, expected_key(role).rsplit("/", 1)[1]]
    # reliability:durability:history,depth:deadline:lifespan:liveliness, defaults left empty
    qos = pub[12].split(":")
    assert len(qos) == 6 and qos[0] == qos[1] == "" and qos[2].split(",") == ["", "10"]
    assert qos[3:] == [",", ",", ",,"]
    # every token is withdrawn when its side ends
    gone = {k for k, kind in published["tokens"] if kind == zenoh.SampleKind.DELETE}
    assert "/".join(node) in gone and "/".join(pub) in gone


def messages(published, role: str) -> list[tuple[bytes, bytes]]:
    return [(p, a) for k, p, a in published["samples"] if k == expected_key(role)]


@pytest.mark.parametrize("role", ROLES)
def test_the_attachment_is_sequence_timestamp_and_gid(published, role):
    msgs = messages(published, role)
    gid = xxhash.xxh3_128_intdigest("/".join(tokens_of(published, role)["MP"]).encode())
    seqs = []
    for _, a in msgs:
        assert len(a) == 33 and a[16] == 16
        seqs.append(int.from_bytes(a[:8], "little", signed=True))
        stamp = int.from_bytes(a[8:16], "little", signed=True)
        assert abs(stamp - time.time_ns()) < 86400e9     # ns since the epoch, not since boot
        assert a[17:] == gid.to_bytes(16, "little")
    # one counter per publisher, from 1, each message the next (a late subscriber misses the
    # first few)
    assert seqs and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    sent = published["summaries"][role]["stream"]["ros2"]["sent"]
    assert seqs[-1] == sent and len(seqs) >= sent // 4


@pytest.mark.parametrize("role", ROLES)
def test_the_payload_is_the_logs_joint_state_in_si(published, role):
    ticks = [r for _, r in published["logs"][role].messages[f"/{role}/tick"]]
    times = [t for t, _ in published["logs"][role].messages[f"/{role}/tick"]]
    assert published["summaries"][role]["stream"]["dropped"] == 0
    stamps, got, want = [], [], []
    for payload, a in messages(published, role):
        k = int.from_bytes(a[:8], "little") - 1          # the k-th tick streamed
        i = k * EVERY                                    # the tick's index in the log
        rec = ticks[i]
        assert rec["seq"] == i
        m = TYPESTORE.deserialize_cdr(payload, "sensor_msgs/msg/JointState")
        assert list(m.name) == ["joint0"]
        got.append((m.position[0], m.velocity[0], m.effort[0]))
        want.append((rec["x1"] / DEG_PER_RAD, rec["x2"] / DEG_PER_RAD, rec["u_f"] * NM_PER_UNIT))
        stamps.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, times[i]))
    # the same conversion written twice (Python floats here, numpy arrays in the publisher)
    for k, field in enumerate(("position", "velocity", "effort")):
        assert_ulps_close([g[k] for g in got], [w[k] for w in want], what=f"{role} {field}")
    # the header stamp is the tick's log time (wall clock, as the log dates it)
    assert all(s == t for s, t in stamps)
    assert published["logs"][role].wall_clock
    assert len({m for m in (r["x1"] for r in ticks)}) > 10         # the arm moved


def test_a_bad_ros2_name_is_one_line_and_exit_2(tmp_path):
    r = subprocess.run([*teleop_cmd(), "master", "--set", "ros2.enabled=true",
                        "--set", 'ros2.node="a/b"', "--log", str(tmp_path / "m.mcap")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "ros2.node" in lines[0], r.stderr
