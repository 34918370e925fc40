"""A stranger on the pair's Zenoh network: it has read docs/wire.md but holds no key.

Publishes, on both roles' state keys for a bounded time, per role, at 1 kHz
- ``forged``: a well-formed version-2 message signed with a key of its own, copying the genuine
  sender's epoch and echo (so only the MAC can tell), with a huge ``seq`` and an absurd state;
and once every `OTHERS_EVERY` ticks each of
- ``garbage``: random bytes of a length that is not a message's;
- ``replay``: the first genuine message it captured of that role in this run (stale: the
  receiver has accepted newer ones of the same epoch);
- ``old``: with ``--replay FILE``, the next genuine message recorded in an earlier run of the pair.
It starts only once it has heard both roles (so the sides' subscriptions reach it) and waits for
its messages to be sent before it closes. ``--record FILE`` keeps the genuine messages it heard.
Prints one JSON line: {"sent": {role: {kind: count}}, "recorded": n}.

Run: python tests/link_forger.py SESSION SECONDS [--record FILE] [--replay FILE] ENDPOINT...
"""

import argparse
import json
import os
import struct
import sys
import threading
import time

import zenoh

from common.packet import Packet
from transport import wire
from transport.keys import ROLES, state_key
from transport.wire import Message, encode, session_id

HEAR_WAIT_S = 15.0
SETTLE_S = 0.3
RECORD_MAX = 4000          # genuine messages kept per role
KINDS = ("forged", "garbage", "replay", "old")
OTHERS_EVERY = 4            # ticks between two of each other kind
_U64 = struct.Struct("<Q")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("session")
    ap.add_argument("seconds", type=float)
    ap.add_argument("endpoints", nargs="+")
    ap.add_argument("--record")
    ap.add_argument("--replay")
    a = ap.parse_args()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps(a.endpoints))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    sid = session_id(a.session)
    own_key = os.urandom(32)
    newest: dict[str, bytes] = {}
    recorded: dict[str, list[bytes]] = {r: [] for r in ROLES}
    old: dict[str, list[bytes]] = {r: [] for r in ROLES}
    if a.replay:
        with open(a.replay) as f:
            for line in f:
                rec = json.loads(line)
                old[rec["role"]].append(bytes.fromhex(rec["data"]))
    lock = threading.Lock()
    sent = {r: dict.fromkeys(KINDS, 0) for r in ROLES}
    with zenoh.open(conf) as z:
        pubs = {r: z.declare_publisher(state_key(a.session, r), express=True,
                                       congestion_control=zenoh.CongestionControl.BLOCK,
                                       allowed_destination=zenoh.Locality.REMOTE)
                for r in ROLES}

        def capture(role):
            def cb(sample):
                data = sample.payload.to_bytes()
                with lock:
                    if len(data) == wire.SIZE and data[:4] == b"TLOP":
                        newest.setdefault(role + ":first", data)
                        newest[role] = data
                        if a.record and len(recorded[role]) < RECORD_MAX:
                            recorded[role].append(data)
            return cb
        # only what the sides send: never its own messages (Zenoh delivers those locally too)
        subs = [z.declare_subscriber(state_key(a.session, r), capture(r),
                                     allowed_origin=zenoh.Locality.REMOTE) for r in ROLES]
        end = time.monotonic() + HEAR_WAIT_S
        while time.monotonic() < end:
            with lock:
                if all(r in newest for r in ROLES):
                    break
            time.sleep(0.01)
        else:
            print(json.dumps({"error": "did not hear both roles"}), flush=True)
            return 1
        time.sleep(SETTLE_S)
        t = time.monotonic()
        end = t + a.seconds
        k = 0
        while t < end:
            for role in ROLES:
                with lock:
                    genuine, first = newest[role], newest[role + ":first"]
                epoch, echo_epoch = _U64.unpack_from(genuine, 16)[0], _U64.unpack_from(genuine, 40)[0]
                pub = pubs[role]
                forged = Message(role, sid, 2 ** 62 + k, time.monotonic_ns(), 0, 0, 0,
                                 Packet(5.0, 0.0, 12.5), 0, epoch + (k % 2) * 2 ** 40, echo_epoch)
                pub.put(encode(forged, own_key))
                sent[role]["forged"] += 1
                if k % OTHERS_EVERY:
                    continue
                n = 1 + (k * 37) % 200
                if n in (wire.SIZE, wire.V1_SIZE):
                    n += 1
                pub.put(os.urandom(n))
                sent[role]["garbage"] += 1
                pub.put(first)
                sent[role]["replay"] += 1
                if old[role]:
                    pub.put(old[role][k % len(old[role])])
                    sent[role]["old"] += 1
            k += 1
            t += 1e-3
            d = t - time.monotonic()
            if d > 0:
                time.sleep(d)
        for s in subs:
            s.undeclare()
        for p in pubs.values():
            p.undeclare()
        time.sleep(SETTLE_S)        # what is queued leaves before the session closes
    n_rec = 0
    if a.record:
        with open(a.record, "w") as f:
            for role, msgs in recorded.items():
                for m in msgs:
                    f.write(json.dumps({"role": role, "data": m.hex()}) + "\n")
                    n_rec += 1
    print(json.dumps({"sent": sent, "recorded": n_rec}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
