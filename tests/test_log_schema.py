"""Every message of a real two-process run matches its channel's JSON Schema, as stored in the
MCAP file."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from common.log.mcaplog import read_log
from runtime_support import Sides, free_port

pytestmark = pytest.mark.timeout(120)

ROLES = ("master", "slave")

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
    assert {f"/{role}/{c}" for c in ("tick", "events", "link", "loop")} <= set(topics), topics
    validators = {}
    for topic, name, schema, msg in msgs:
        if topic not in validators:
            cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft202012Validator)
            cls.check_schema(schema)
            validators[topic] = cls(schema)
        errors = [f"{list(e.path)}: {e.message}" for e in validators[topic].iter_errors(msg)]
        assert not errors, (topic, name, errors, msg)
    # the values that have none are left out, and read back as None: the events before the
    # coupling have no experiment time, the slave has no operator target
    events = [m for t, _, _, m in msgs if t == f"/{role}/events"]
    assert events[0]["kind"] == "start" and "t_s" not in events[0]
    assert read_log(pair[role]).messages[f"/{role}/events"][0][1]["t_s"] is None
    if role == "slave":
        ticks = read_log(pair[role]).arrays("/slave/tick")
        assert len(ticks["x_h"]) == topics["/slave/tick"] and all(map(math.isnan, ticks["x_h"]))
