"""A test peer process: one side of a Zenoh link at 1 kHz for a bounded number of ticks.

Publishes values that are a function of (tag, seq) and checks that every remote value it reads
is the function of its seq with the expected tag. Prints one JSON line: what it saw and stats.
Run: python tests/link_peer.py ROLE TICKS WAIT_S TAG EXPECT_TAG [--set KEY=VALUE ...]
"""

import json
import sys
import time

from common.packet import Packet
from common.config import load_config
from transport.link import open_link


def values(tag: int, seq: int) -> Packet:
    return Packet(seq * 0.25, -float(seq), seq / 7.0, float(tag), 1e-3 * seq, -2.5)


def main() -> int:
    role, ticks, wait_s, tag, expect = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), \
        int(sys.argv[4]), int(sys.argv[5])
    overrides = [a for a in sys.argv[6:] if a != "--set"]
    cfg = load_config(None, overrides)
    seen, mismatches, first = set(), 0, None
    with open_link("zenoh", cfg, role) as link:
        t = time.monotonic()
        heard_by = t + wait_s
        n_pub = 0
        k = 0                       # ticks counted from the first message heard (or wait_s)
        while k < ticks:
            n_pub += 1
            assert link.publish(values(tag, n_pub)) == n_pub
            r = link.newest()
            if r is not None:
                first = first or r.seq
                seen.add(r.seq)
                if r.packet != values(expect, r.seq):
                    mismatches += 1
            if r is not None or time.monotonic() >= heard_by:
                k += 1
            t += 1e-3
            d = t - time.monotonic()
            if d > 0:
                time.sleep(d)
        st = link.stats()
    print(json.dumps({"first_seq": first, "newest_seq": st["newest_seq"], "distinct": len(seen),
                      "mismatches": mismatches, "stats": st}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
