"""`teleop bench link`: round-trip time over Zenoh against a plain UDP socket pair.

Two processes (this one as master, a child started with ``python -m sim.bench.link --echo``
as slave) exchange state at 1 kHz each way, exactly as the control loops do: every tick each
side publishes its state and reads the newest remote one. The round trip is measured by the
link itself from the echo fields (``now − echo_send − hold``), so it is the network plus the
receive path, excluding how long a side held the message until its next tick. The same
exchange is then run over a UDP socket pair (the same wire format and link logic) as the
baseline, and the p50 ratio is reported.

Both run in the receive mode the loop uses (``zenoh.receive``, or ``--receive``). With a
callback mode each end stamps a message on arrival (Zenoh's callback; a receive thread for
UDP). With ``poll`` a message is stamped when it is taken: each end then takes what arrived
every ``--poll-us`` between ticks (Zenoh's ring; the UDP socket, non-blocking), so both round
trips are measured to within that slice, not to the next tick.

`mac_cost` times what authentication adds per tick: one MAC to sign the message sent and one
to verify the message received (``mac_us``), beside the same with HMAC-SHA-256 for the choice
of `transport.wire.mac`. Both processes share an ephemeral key (``$TELEOP_LINK_KEY``).
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import json
import os
import secrets
import socket
import subprocess
import sys
import threading
import time
from typing import Any

from common.packet import Packet
from common.config import Config, load_config
from common.errors import ConfigError, LinkError

from transport import wire
from transport.auth import KEY_ENV
from transport.link import Link, open_link
from transport.ports import free_port

PERIOD_NS = 1_000_000
WARMUP_S = 0.3
CONNECT_WAIT_S = 10.0
CHILD_GRACE_S = 30.0
UDP_POLL_S = 0.05


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=3.0, help="measured exchange time (s)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--lowlatency", action="store_true", help="Zenoh lowlatency transport")
    p.add_argument("--spin-us", type=float, default=0.0,
                   help="busy-wait the last N µs before each tick instead of sleeping")
    p.add_argument("--receive", choices=("callback", "direct", "poll"), default=None,
                   help="zenoh.receive of both sides (default: the config's, what the loop uses)")
    p.add_argument("--poll-us", type=float, default=20.0,
                   help="receive = poll: between ticks both ends (Zenoh's ring and the UDP "
                        "socket alike) take what arrived every N µs (default 20)")
    p.add_argument("--skip-udp", action="store_true", help="Zenoh only (no baseline, no ratio)")
    p.add_argument("--pin", action="store_true",
                   help="both processes on CPU 0 (os.sched_setaffinity)")
    # the child's side of the exchange
    p.add_argument("--echo", choices=("zenoh", "udp"), help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, help=argparse.SUPPRESS)
    p.add_argument("--peer-port", type=int, help=argparse.SUPPRESS)


class UdpLink(Link):
    """The baseline: the same link logic over one UDP socket, with a receive thread."""

    kind = "udp"

    def __init__(self, cfg: Config, role: str, port: int, peer_port: int, poll: bool = False):
        super().__init__(cfg, role)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind(("127.0.0.1", port))
        except OSError as err:
            self._sock.close()
            self.closed = True
            raise LinkError(f"udp bench link: cannot bind 127.0.0.1:{port}: {err.strerror}") from err
        self._peer = ("127.0.0.1", peer_port)
        self._stop = threading.Event()
        self._poll = poll
        self._thread: threading.Thread | None = None
        if poll:        # as zenoh.receive = "poll": the caller's thread empties the socket
            self._sock.setblocking(False)
            return
        self._sock.settimeout(UDP_POLL_S)
        self._thread = threading.Thread(target=self._rx, name="udp-link-rx", daemon=True)
        self._thread.start()

    def _pull(self, now_ns: int) -> None:
        if not self._poll:
            return
        while True:
            try:
                data = self._sock.recv(2048)
            except (BlockingIOError, OSError):
                return
            self._take(data, now_ns)

    def _rx(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(2048)
            except socket.timeout:
                continue
            except OSError:
                return
            self._on_bytes(data, time.monotonic_ns())

    def _send(self, data: bytes, now_ns: int) -> None:
        try:
            self._sock.sendto(data, self._peer)
        except OSError:
            self._tx_errors += 1

    def _close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self._sock.close()


MAC_ROUNDS = 20000


def mac_cost(rounds: int = MAC_ROUNDS) -> dict[str, float]:
    """µs per tick of sign + verify: keyed BLAKE2b-128 (what the wire uses) and HMAC-SHA-256
    truncated to 128 bits (the alternative), best of three runs of `rounds` each."""
    key = secrets.token_bytes(32)
    body = wire.encode(wire.Message("master", 1, 1, 1, 1, 1, 1, Packet(1.0, 2.0, 3.0)), key)
    body = body[:wire.SIZE - wire.MAC_SIZE]
    tag = wire.mac(key, body)

    def blake() -> None:
        wire.mac(key, body)
        hmac.compare_digest(wire.mac(key, body), tag)

    def sha() -> None:
        hmac.digest(key, body, hashlib.sha256)[:16]
        hmac.compare_digest(hmac.digest(key, body, hashlib.sha256)[:16], tag)

    out = {}
    for name, fn in (("blake2b", blake), ("hmac_sha256", sha)):
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter_ns()
            for _ in range(rounds):
                fn()
            best = min(best, (time.perf_counter_ns() - t0) / rounds / 1e3)
        out[name] = round(best, 3)
    return out


def _sleep_until(target_ns: int, spin_ns: int) -> None:
    d = target_ns - spin_ns - time.monotonic_ns()
    if d > 0:
        time.sleep(d * 1e-9)
    while time.monotonic_ns() < target_ns:
        pass


def _poll_until(link: Link, target_ns: int, slice_ns: int) -> None:
    """Wait to `target_ns` taking what arrived every `slice_ns` (a polled link stamps arrival
    when it is taken: the transport's round trip is then measured to within a slice)."""
    while True:
        now = time.monotonic_ns()
        link.newest(now)
        if now >= target_ns:
            return
        time.sleep(min(slice_ns, target_ns - now) * 1e-9)


def exchange(link: Link, seconds: float, spin_us: float, poll_us: float = 0.0) -> dict[str, Any]:
    """Warm up until the remote is heard (bounded), then exchange at 1 kHz; the link's stats.
    `poll_us` > 0: between ticks, take what arrived every `poll_us` instead of sleeping."""
    spin_ns = int(spin_us * 1000)
    if poll_us > 0.0:
        from common.runtime.pacer import TIMER_SLACK_NS, set_timer_slack
        set_timer_slack(TIMER_SLACK_NS)
        slice_ns = int(poll_us * 1000)

        def wait(target: int, spin: int) -> None:
            _poll_until(link, target, slice_ns)
    else:
        wait = _sleep_until
    t = time.monotonic_ns()
    heard_by = t + int(CONNECT_WAIT_S * 1e9)
    warm_until = None
    k = 0
    while True:
        link.publish(Packet(k * 1e-3, 1.0, -1.0))
        now = time.monotonic_ns()
        if warm_until is None and link.newest(now) is not None:
            warm_until = now + int(WARMUP_S * 1e9)
        if (warm_until is not None and now >= warm_until) or now >= heard_by:
            break
        t += PERIOD_NS
        k += 1
        wait(t, spin_ns)
    link.stats(reset=True)
    n = int(round(seconds * 1e9 / PERIOD_NS))
    for _ in range(n):
        link.publish(Packet(k * 1e-3, 1.0, -1.0))
        link.newest()
        t += PERIOD_NS
        k += 1
        wait(t, spin_ns)
    return link.stats()


def _overrides(kind: str, role: str, port: int, lowlatency: bool, receive: str | None = None
               ) -> list[str]:
    if kind == "udp":
        return ["link.session=\"bench\""]
    ep = f"[\"tcp/127.0.0.1:{port}\"]"
    return ["link.session=\"bench\"", f"zenoh.{'listen' if role == 'master' else 'connect'}={ep}",
            "zenoh.scouting=\"off\"", f"zenoh.lowlatency={'true' if lowlatency else 'false'}",
            *([f"zenoh.receive=\"{receive}\""] if receive else [])]


def _open(kind: str, role: str, port: int, peer_port: int, lowlatency: bool,
          receive: str | None = None) -> Link:
    cfg = load_config(None, _overrides(kind, role, port, lowlatency, receive))
    if kind == "udp":
        return UdpLink(cfg, role, port, peer_port, poll=_receive(receive) == "poll")
    return open_link("zenoh", cfg, role)


def _receive(receive: str | None) -> str:
    """The receive mode: the one asked for, else the loop's (the config's default)."""
    return receive or load_config(None, []).zenoh.receive


def _poll_us(args: argparse.Namespace) -> float:
    return args.poll_us if _receive(args.receive) == "poll" else 0.0


def _pin() -> None:
    try:
        import os
        os.sched_setaffinity(0, {0})
    except (OSError, AttributeError):
        pass


def _child(args: argparse.Namespace) -> int:
    if args.pin:
        _pin()
    with _open(args.echo, "slave", args.port, args.peer_port, args.lowlatency,
               args.receive) as link:
        st = exchange(link, args.seconds, args.spin_us, _poll_us(args))
    print(json.dumps(st), flush=True)
    return 0


def _run_pair(kind: str, args: argparse.Namespace) -> tuple[dict, dict]:
    """(master's stats, slave's stats) of one exchange between this process and a child."""
    port, peer_port = free_port(), free_port()
    cmd = [sys.executable, "-m", "sim.bench.link", "--echo", kind, "--seconds",
           str(args.seconds), "--spin-us", str(args.spin_us)]
    if kind == "udp":
        cmd += ["--port", str(peer_port), "--peer-port", str(port)]
    else:
        cmd += ["--port", str(port)]
    if args.lowlatency:
        cmd.append("--lowlatency")
    cmd += ["--receive", _receive(args.receive), "--poll-us", str(args.poll_us)]
    if args.pin:
        cmd.append("--pin")
    with _open(kind, "master", port, peer_port, args.lowlatency, args.receive) as link:
        child = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            mine = exchange(link, args.seconds, args.spin_us, _poll_us(args))
            out, err = child.communicate(timeout=args.seconds + CHILD_GRACE_S)
        except BaseException:
            child.kill()
            child.communicate()
            raise
    if child.returncode != 0 or not out.strip():
        tail = err.strip().splitlines()[-1:] or ["no output"]
        raise LinkError(f"bench link: the {kind} echo process failed "
                        f"(exit {child.returncode}): {tail[0]}")
    return mine, json.loads(out.strip().splitlines()[-1])


def _summary(mine: dict, theirs: dict) -> dict[str, Any]:
    r = mine["rtt_ms"]
    us = {k: (round(r[k] * 1000, 1) if r[k] is not None else None) for k in ("p50", "p90", "p99", "max")}
    ow = {d: {k: (round(s["one_way_ms"][k] * 1000, 1) if s["one_way_ms"][k] is not None else None)
              for k in ("p50", "p99", "max")} for d, s in (("m2s", theirs), ("s2m", mine))}
    return {"rtt_us": us, "rtt_n": r["n"], "one_way_us": ow,
            "loss_m2s": theirs["loss"], "loss_s2m": mine["loss"],
            "loss": (theirs["loss"] + mine["loss"]) / 2.0,
            "rx": {"m2s": theirs["rx"], "s2m": mine["rx"]}}


def run(args: argparse.Namespace) -> int:
    if not args.seconds > 0.0:
        raise ConfigError(f"bench link --seconds: {args.seconds!r} must be > 0")
    if not 0.0 <= args.spin_us < PERIOD_NS / 1000:
        raise ConfigError(f"bench link --spin-us: {args.spin_us!r} must be in [0, 1000)")
    if args.echo:
        return _child(args)
    if args.pin:
        _pin()
    os.environ.setdefault(KEY_ENV, secrets.token_hex(32))    # the child inherits it
    mac = mac_cost()
    results: dict[str, Any] = {}
    for kind in (("zenoh",) if args.skip_udp else ("udp", "zenoh")):
        results[kind] = _summary(*_run_pair(kind, args))
    z = results["zenoh"]
    out: dict[str, Any] = {
        "zenoh_rtt_us": z["rtt_us"], "loss": z["loss"],
        "zenoh": z, "seconds": args.seconds, "rate_hz": 1e9 / PERIOD_NS,
        "options": {"receive": _receive(args.receive), "poll_us": _poll_us(args),
                    "lowlatency": args.lowlatency, "spin_us": args.spin_us, "pin": args.pin},
        "mac_us": mac["blake2b"], "mac_us_hmac_sha256": mac["hmac_sha256"],
    }
    if "udp" in results:
        u = results["udp"]
        out["udp_rtt_us"] = u["rtt_us"]
        out["udp"] = u
        zp, up = z["rtt_us"]["p50"], u["rtt_us"]["p50"]
        out["ratio_p50"] = round(zp / up, 2) if zp and up else None
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    opts = ", ".join(f"{k}={v}" for k, v in out["options"].items())
    print(f"link bench: {args.seconds:g} s at 1 kHz each way on loopback ({opts})")
    print(f"{'round trip (µs)':<18}{'p50':>8}{'p90':>8}{'p99':>8}{'max':>9}{'loss':>9}  one-way p50 m2s/s2m")
    for kind, res in results.items():
        r = res["rtt_us"]
        ow = res["one_way_us"]
        print(f"{kind:<18}" + "".join(f"{_fmt(r[k]):>8}" for k in ("p50", "p90", "p99"))
              + f"{_fmt(r['max']):>9}{res['loss']:>9.2%}  {_fmt(ow['m2s']['p50'])}/"
              f"{_fmt(ow['s2m']['p50'])}")
    print(f"MAC sign + verify per tick: {mac['blake2b']:.2f} µs (BLAKE2b-128; HMAC-SHA-256 "
          f"{mac['hmac_sha256']:.2f} µs)")
    if out.get("ratio_p50") is not None:
        verdict = "met" if out["ratio_p50"] <= 2.0 else "NOT met"
        print(f"zenoh / udp p50 ratio: {out['ratio_p50']:.2f} (target ≤ 2: {verdict})")
    return 0


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.bench.link")
    add_arguments(p)
    return run(p.parse_args(argv))


# The echo peer (`--echo`) this bench starts as its second process,
# `python -m sim.bench.link`: the module alone starts in a third of the time `teleop`
# takes (it imports every command). Users run `teleop bench link`.
if __name__ == "__main__":
    sys.exit(main())
