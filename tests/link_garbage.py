"""A hostile peer: publishes garbage, foreign-session, wrong-role, non-finite and replayed
messages on both state keys of a session, for a bounded time. Prints counts as JSON.
Run: python tests/link_garbage.py SESSION SECONDS ENDPOINT [ENDPOINT ...]
"""

import json
import math
import os
import sys
import threading
import time

import zenoh

from common.packet import Packet
from transport.keys import ROLES, state_key
from transport.wire import Message, encode, session_id


def main() -> int:
    session, seconds, endpoints = sys.argv[1], float(sys.argv[2]), sys.argv[3:]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps(endpoints))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    sent = dict.fromkeys(("size", "magic", "checksum", "session", "role", "nonfinite", "stale"), 0)
    sid = session_id(session)
    captured: dict[str, bytes] = {}
    lock = threading.Lock()
    with zenoh.open(conf) as z:
        pubs = {r: z.declare_publisher(state_key(session, r)) for r in ROLES}

        def capture(role):
            def cb(sample):
                with lock:
                    captured[role] = sample.payload.to_bytes()
            return cb
        subs = [z.declare_subscriber(state_key(session, r), capture(r)) for r in ROLES]
        end = time.monotonic() + seconds
        big = 10**12
        while time.monotonic() < end:
            for role in ROLES:
                other = "slave" if role == "master" else "master"
                pub = pubs[role]
                pub.put(os.urandom(1 + int.from_bytes(os.urandom(1), "little") % 200))
                sent["size"] += 1
                good = encode(Message(role, sid, big, 0, 0, 0, 0, Packet(1e9, 1e9, 1e9)))
                pub.put(b"JUNK" + good[4:])
                sent["magic"] += 1
                pub.put(good[:50] + bytes([good[50] ^ 0x10]) + good[51:])
                sent["checksum"] += 1
                pub.put(encode(Message(role, session_id(session + "-other"), big, 0, 0, 0, 0,
                                       Packet(1e9, 1e9, 1e9))))
                sent["session"] += 1
                pub.put(encode(Message(other, sid, big, 0, 0, 0, 0, Packet(1e9, 1e9, 1e9))))
                sent["role"] += 1
                pub.put(encode(Message(role, sid, big, 0, 0, 0, 0, Packet(math.nan, 0.0, 0.0))))
                sent["nonfinite"] += 1
                with lock:
                    replay = captured.get(role)
                if replay is not None:
                    pub.put(replay)
                    sent["stale"] += 1
            time.sleep(0.002)
        for s in subs:
            s.undeclare()
    print(json.dumps({"sent": sent}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
