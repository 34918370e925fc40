"""`teleop bench frozen-peer`: how long the loop's publish can block when the other side freezes.

A peer that is frozen rather than gone (a process stopped in a debugger or by SIGSTOP, a host
that hangs) keeps its TCP connection open but reads nothing. This process (the master) and a
child (the slave) exchange state over the real Zenoh link at `--rate`; once the slave is heard,
it is stopped with SIGSTOP and the master goes on publishing `--joints`-joint messages for
`--seconds`, timing each `Link.publish` as the loop would see it. Zenoh's lease
(`zenoh.lease_ms`) ends the session when the peer is silent that long.

Zenoh's queued transport (the default) drops a message it cannot queue after a bounded wait
(`transport/link/tx/queue/congestion_control/drop/wait_before_drop`, 1 ms by default); the
`lowlatency` transport writes the socket from the caller's thread, so once the socket's buffers
are full a publish blocks until the lease closes the session. A watchdog ends the measurement
`--watchdog-s` after the window if a publish is still blocked, and reports it as blocked.
"""

from __future__ import annotations

import argparse
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any

import numpy as np

from common.cli.helpers import print_json
from common.config import load_config
from common.errors import ConfigError, LinkError
from common.packet import Packet

from transport.auth import KEY_ENV
from transport.link import Link, open_link
from transport.ports import free_port

HEAR_WAIT_S = 10.0
WATCHDOG_S = 10.0
CHILD_LIFE_S = 120.0          # the child ends by itself even if never killed


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--joints", type=int, default=1, help="joints a message carries (default 1)")
    p.add_argument("--rate", type=float, default=1000.0, help="messages a second (default 1000)")
    p.add_argument("--seconds", type=float, default=10.0,
                   help="how long to publish after the peer froze (default 10)")
    p.add_argument("--lowlatency", action="store_true", help="Zenoh lowlatency transport")
    p.add_argument("--lease-ms", type=int, default=None,
                   help="zenoh.lease_ms of both sides (default: the config's)")
    p.add_argument("--watchdog-s", type=float, default=WATCHDOG_S,
                   help="a publish still blocked this long after the window counts as blocked "
                        f"and ends the run (default {WATCHDOG_S:g})")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--child", type=int, help=argparse.SUPPRESS)     # the slave, on this port


def _config(args: argparse.Namespace, role: str, port: int) -> Any:
    ep = f'["tcp/127.0.0.1:{port}"]'
    sets = ['link.session="frozen"', 'zenoh.scouting="off"',
            f"zenoh.lowlatency={'true' if args.lowlatency else 'false'}",
            f"zenoh.{'listen' if role == 'master' else 'connect'}={ep}", f"joints={args.joints}"]
    if args.lease_ms is not None:
        sets.append(f"zenoh.lease_ms={args.lease_ms}")
    return load_config(None, sets)


def _packet(joints: int, k: int) -> Packet:
    if joints == 1:
        return Packet(k * 1e-3, 0.0, 0.0)
    z = np.zeros(joints)
    return Packet(z + k * 1e-3, z, z, z, z, z)


def _die_with_parent() -> None:
    """Linux: SIGKILL this process when its parent ends, so a child left stopped by SIGSTOP does
    not outlive a master that was killed (a stopped process still takes SIGKILL)."""
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))    # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _child(args: argparse.Namespace) -> int:
    _die_with_parent()
    with open_link("zenoh", _config(args, "slave", args.child), "slave") as link:
        end = time.monotonic() + CHILD_LIFE_S
        k = 0
        while time.monotonic() < end:
            link.publish(_packet(args.joints, k))
            link.newest()
            k += 1
            time.sleep(1.0 / args.rate)
    return 0


def _report(out: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print_json(out)
        sys.stdout.flush()          # the watchdog leaves with os._exit
        return
    o = out["options"]
    print(f"frozen peer: {o['joints']} joint(s), {o['rate_hz']:g} Hz, lowlatency "
          f"{o['lowlatency']}, lease {o['lease_ms']} ms, {o['seconds']:g} s after SIGSTOP")
    if out["blocked"]:
        print(f"  a publish was still blocked {out['blocked_s']:.1f} s after it began "
              f"(the watchdog ended the run)")
    else:
        print(f"  publish: worst {out['worst_ms']:.2f} ms ({out['worst_at_s']:.2f} s after the "
              f"freeze), p99 {out['p99_ms']:.3f} ms, {out['over_1ms']} of {out['published']} over 1 ms")
    print(f"  Zenoh dropped the frozen peer: {out['peer_dropped']}", flush=True)


def _measure(args: argparse.Namespace, link: Link, child: subprocess.Popen, err: Any,
             lease_ms: int) -> dict[str, Any]:
    period = 1.0 / args.rate
    end = time.monotonic() + HEAR_WAIT_S
    k = 0
    while link.newest() is None:
        if time.monotonic() > end or child.poll() is not None:
            child.kill()
            child.wait()
            err.seek(0)
            tail = err.read().decode(errors="replace").strip().splitlines()
            raise LinkError(f"bench frozen-peer: the slave was not heard within {HEAR_WAIT_S:g} s"
                            + (f" ({tail[-1]})" if tail else ""))
        link.publish(_packet(args.joints, k))
        k += 1
        time.sleep(period)
    os.kill(child.pid, signal.SIGSTOP)
    frozen = time.monotonic()
    times: list[int] = []
    worst, worst_at = 0, 0.0
    state = {"started": 0.0, "done": False}
    lock = threading.Lock()
    out: dict[str, Any] = {"options": {"joints": args.joints, "rate_hz": args.rate,
                                       "seconds": args.seconds, "lowlatency": args.lowlatency,
                                       "lease_ms": lease_ms}}

    def watchdog() -> None:
        # a publish that never returns: say so, end the child, and leave without closing the
        # session (closing would wait on the same blocked socket)
        with lock:
            if state["done"]:
                return
            state["done"] = True
        out.update(blocked=True, blocked_s=time.monotonic() - state["started"],
                   published=len(times), peer_dropped=None)
        _report(out, args.json)
        child.kill()
        os._exit(0)

    dog = threading.Timer(args.seconds + args.watchdog_s, watchdog)
    dog.daemon = True
    dog.start()
    nxt = time.monotonic()
    while time.monotonic() - frozen < args.seconds:
        k += 1
        state["started"] = time.monotonic()
        a = time.perf_counter_ns()
        link.publish(_packet(args.joints, k))
        d = time.perf_counter_ns() - a
        times.append(d)
        if d > worst:
            worst, worst_at = d, time.monotonic() - frozen
        link.newest()
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))
    with lock:
        if state["done"]:               # the watchdog is reporting and ending the run
            threading.Event().wait(60.0)
        state["done"] = True
    dog.cancel()
    ms = np.array(times or [0]) / 1e6
    out.update(blocked=False, worst_ms=round(worst / 1e6, 3), worst_at_s=round(worst_at, 2),
               p99_ms=round(float(np.percentile(ms, 99)), 3), over_1ms=int((ms > 1.0).sum()),
               published=len(times), peer_dropped=link.peers() == 0)
    return out


def run(args: argparse.Namespace) -> int:
    if args.child is not None:
        return _child(args)
    if not 1 <= args.joints <= 64:
        raise ConfigError(f"bench frozen-peer --joints: {args.joints!r} must be in 1-64")
    if not 1.0 <= args.rate <= 5000.0:
        raise ConfigError(f"bench frozen-peer --rate: {args.rate!r} must be in 1-5000 Hz")
    if not 0.5 <= args.seconds <= 60.0:
        raise ConfigError(f"bench frozen-peer --seconds: {args.seconds!r} must be in 0.5-60")
    if not 0.1 <= args.watchdog_s <= 60.0:
        raise ConfigError(f"bench frozen-peer --watchdog-s: {args.watchdog_s!r} must be in 0.1-60")
    os.environ.setdefault(KEY_ENV, secrets.token_hex(32))     # the child inherits it
    port = free_port()
    cmd = [sys.executable, "-m", "sim.bench.frozen", "--child", str(port), "--joints",
           str(args.joints), "--rate", str(args.rate)]
    if args.lowlatency:
        cmd.append("--lowlatency")
    if args.lease_ms is not None:
        cmd += ["--lease-ms", str(args.lease_ms)]
    cfg = _config(args, "master", port)
    with open_link("zenoh", cfg, "master") as link:
        # the child's errors to a file, not a pipe nobody reads while it runs
        err = tempfile.TemporaryFile()
        child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
        try:
            out = _measure(args, link, child, err, cfg.zenoh.lease_ms)
        finally:
            child.kill()
            child.wait()
            err.close()
    _report(out, args.json)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.bench.frozen")
    add_arguments(p)
    return run(p.parse_args(argv))


# The peer (`--child`) this bench starts and then freezes,
# `python -m sim.bench.frozen`: the module alone starts in a third of the time `teleop`
# takes (it imports every command). Users run `teleop bench frozen-peer`.
if __name__ == "__main__":
    sys.exit(main())
