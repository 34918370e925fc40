"""Every message of a real two-process run matches its channel's JSON Schema, as stored in the
MCAP file; the events are also in Foxglove's `foxglove.Log`; docs/foxglove-layout.json names only
topics and fields the logs hold."""

from __future__ import annotations

import json
import math
import re
from collections import Counter, defaultdict
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from common.log.mcaplog import read_log
from runtime_support import Sides, free_port

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "docs" / "foxglove-layout.json"
ROLES = ("master", "slave")

# foxglove.Log as https://docs.foxglove.dev/docs/visualization/message-schemas/log describes it,
# written out here independently of the copy the logger stores
FOXGLOVE_LOG = {
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "required": ["sec", "nsec"],
                      "properties": {"sec": {"type": "integer", "minimum": 0},
                                     "nsec": {"type": "integer", "minimum": 0,
                                              "maximum": 999_999_999}}},
        "level": {"enum": [0, 1, 2, 3, 4, 5]},     # UNKNOWN DEBUG INFO WARNING ERROR FATAL
        "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """A one-second run of `teleop master` and `teleop slave` over Zenoh on loopback."""
    tmp = tmp_path_factory.mktemp("schema")
    sides = Sides(tmp)
    ep = f'"tcp/127.0.0.1:{free_port()}"'
    common = ["link.session=schema-test", "runtime.duration_s=1", "runtime.wait_for_peer_s=20"]
    try:
        sides.start("master", *common, f"zenoh.listen=[{ep}]")
        sides.start("slave", *common, f"zenoh.connect=[{ep}]")
        for role in ROLES:
            assert sides.wait(role, 60) == 0, sides.stderr(role)
    finally:
        sides.cleanup()
    return {role: sides.log(role) for role in ROLES}


def raw_messages(path: Path) -> list[tuple[str, str, dict, dict]]:
    """(topic, schema name, JSON Schema, message) of every message, as the file stores them."""
    out = []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert schema is not None and schema.encoding == "jsonschema", channel.topic
            assert channel.message_encoding == "json", channel.topic
            out.append((channel.topic, schema.name, json.loads(schema.data),
                        json.loads(message.data)))
    return out


@pytest.mark.parametrize("role", ROLES)
def test_every_message_of_every_channel_matches_its_stored_schema(pair, role):
    msgs = raw_messages(pair[role])
    topics = Counter(t for t, *_ in msgs)
    assert {f"/{role}/{c}" for c in ("tick", "events", "log", "link", "loop")} <= set(topics), topics
    validators = {}
    for topic, name, schema, msg in msgs:
        if topic not in validators:
            cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft202012Validator)
            cls.check_schema(schema)
            validators[topic] = cls(schema)
        errors = [f"{list(e.path)}: {e.message}" for e in validators[topic].iter_errors(msg)]
        assert not errors, (topic, name, errors, msg)
    # every tick field says its unit (issue 12: units at the boundary)
    tick_schema = next(sc for t, _, sc, _ in msgs if t == f"/{role}/tick")
    bare = [k for k, v in tick_schema["properties"].items() if not v.get("description")]
    assert not bare and len(tick_schema["properties"]) > 30, bare
    assert tick_schema["properties"]["x1"]["description"] == "deg"
    # the values that have none are left out, and read back as None: the events before the
    # coupling have no experiment time, the slave has no operator target
    events = [m for t, _, _, m in msgs if t == f"/{role}/events"]
    assert events[0]["kind"] == "waiting" and "t_s" not in events[0]   # for the peer
    assert read_log(pair[role]).messages[f"/{role}/events"][0][1]["t_s"] is None
    if role == "slave":
        ticks = read_log(pair[role]).arrays("/slave/tick")
        assert len(ticks["x_h"]) == topics["/slave/tick"] and all(map(math.isnan, ticks["x_h"]))


@pytest.mark.parametrize("role", ROLES)
def test_events_are_foxglove_log_messages_too(pair, role):
    msgs = raw_messages(pair[role])
    logs = [(n, m) for t, n, _, m in msgs if t == f"/{role}/log"]
    events = [m for t, _, _, m in msgs if t == f"/{role}/events"]
    assert {n for n, _ in logs} == {"foxglove.Log"}
    ref = jsonschema.Draft202012Validator(FOXGLOVE_LOG)
    for _, m in logs:
        ref.validate(m)
    # one Log message per event, in the same order, named after the side, at the level its kind
    # has (a warning or the safe phase WARNING, an error ERROR, the rest INFO)
    assert len(logs) == len(events) and [e["kind"] for e in events][-1] == "disabled"
    for (_, m), e in zip(logs, events):
        assert m["message"].startswith(e["kind"]) and e["detail"] in m["message"], (m, e)
        assert m["name"] == role
        assert m["level"] == {"warning": 3, "safe": 3, "error": 4}.get(e["kind"], 2), (m, e)
    # its timestamp is the log time of the event record beside it
    times = defaultdict(list)
    with open(pair[role], "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            times[channel.topic].append(message.log_time)
    stamps = [m["timestamp"]["sec"] * 1_000_000_000 + m["timestamp"]["nsec"] for _, m in logs]
    assert stamps == times[f"/{role}/log"] == times[f"/{role}/events"]


def plot_paths(layout: dict) -> list[str]:
    return [p["value"] for k, c in layout["configById"].items() if k.startswith("Plot!")
            for p in c["paths"]]


def test_the_foxglove_layout_names_only_what_the_logs_hold(pair):
    layout = json.loads(LAYOUT.read_text())
    fields: dict[str, tuple[str, set[str]]] = {}
    for role in ROLES:
        for topic, name, schema, _ in raw_messages(pair[role]):
            fields[topic] = (name, set(schema.get("properties", {})))
    scripts = {}
    for node in layout["userNodes"].values():
        src = node["sourceCode"]
        inputs = json.loads(re.search(r"export const inputs = (\[.*?\]);", src).group(1))
        output = re.search(r'export const output = "([^"]+)";', src).group(1)
        out_fields = set(re.findall(r"(\w+): number", re.search(r"type Output = \{(.*?)\}", src).group(1)))
        used = set(re.findall(r"event\.message\.(\w+)", src))
        for topic in inputs:
            assert topic in fields and used <= fields[topic][1], (topic, used)
        scripts[output] = out_fields
    panels = set()
    for path in plot_paths(layout):
        topic, _, field = path.partition(".")
        have = scripts[topic] if topic in scripts else fields[topic][1]
        assert field in have, path
        panels.add(topic)
    assert {"/master/tick", "/slave/tick", "/studio_script/sync_error"} <= panels
    logs = [c["topicToRender"] for k, c in layout["configById"].items() if k.startswith("RosOut!")]
    assert sorted(logs) == ["/master/log", "/slave/log"]
    assert all(fields[t][0] == "foxglove.Log" for t in logs)
    # every panel in the configuration is placed in the mosaic, and only those
    placed = set(re.findall(r'"(\w+![\w-]+)"', json.dumps(layout["layout"])))
    assert placed == set(layout["configById"])
