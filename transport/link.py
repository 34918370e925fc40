"""The link between master and slave: publish own state, read the newest remote state.

`open_link(kind, cfg, role)` picks an implementation from `LINK_KINDS`:

- ``inproc``: `InProcessLink`, two ends in one process sharing memory (tests, the simulator);
- ``zenoh``: `transport.zenoh_link.ZenohLink`, the real network.

Every implementation shares the logic of `Link`: messages are encoded with `transport.wire`,
checked by a `wire.Decoder` (rejections counted, never raised), passed through the receiving
direction's `ChannelEmulator` (``link.m2s`` / ``link.s2m``), and the newest delivered one is kept.
Nothing here blocks or waits: ``publish`` sends and returns, ``newest`` returns what is there.

Pairing (wire version 2): every message is authenticated with the pair's key
(`transport.auth`), carries this process's epoch and echoes the peer's. A message becomes the
remote state only once it echoes *this* process's epoch, so neither side counts as coupled before
the other has heard this very process (replays from an earlier run echo an earlier epoch). A
newer authenticated peer epoch is a peer restart: the newest state, the delay and sequence
statistics start again, and `restarts` counts it for the runtime, which ramps in again.

The start handshake: before a side turns its actuator on it only announces itself
(`handshake`: a hello, ``FLAG_HELLO``, zero values that are never taken as a state) until
`peer_authenticated`: a message of the peer's role under the pair's key that echoes this
process's epoch. The epoch is drawn at this start, so no recording can echo it: the peer holds
the key and runs now.

Delivery time is arrival time plus the injected delay. The measured one-way delay is delivery
minus send time when both sides share one clock (``link.shared_clock``), else half of each round
trip (symmetric-path assumption), and an age is then the time since delivery plus half the
smoothed round trip. Round trips come from the echo fields.
"""

from __future__ import annotations

import importlib
import math
import struct
import threading
import time
import weakref
from collections import deque
from typing import Any, NamedTuple

import numpy as np

from common.packet import FLAG_HELLO, FLAG_SAFE, Packet, Received
from common.config import Config
from common.errors import ConfigError, LinkError

from transport import wire
from transport.emulation import ChannelEmulator, percentiles
from transport.auth import link_security
from transport.keys import RECEIVES, check_role, peer_role
from transport.playout import Playout, playout_params
from transport.wire import Decoder, Limits, Message, new_epoch, session_id

REFUSAL_AFTER_S = 2.0       # unauthenticated traffic alone this long: say why, do not wait on
FORCE_LIMIT_PER_U_MAX = 2.0  # default link.max_remote_force: this many times bilateral.u_max
RTT_SMOOTHING = 1.0 / 8.0   # gain of the smoothed round trip, as TCP's SRTT (RFC 6298)
ARRIVALS_KEPT = 256         # newest-so-far messages kept for `Link.drain` (a quarter second)


_OPEN: "weakref.WeakSet[Link]" = weakref.WeakSet()
_new = tuple.__new__


def remote_limits(cfg: Config) -> Limits:
    """What a remote state may physically be: link.max_remote_* or, at 0, the actuator's
    limits (its velocity limit; twice its command saturation, as an external force may exceed
    what the motor pushes), with one loop period of slack between reading and sending."""
    lk = cfg.link
    speed = lk.max_remote_speed_deg_s or math.degrees(cfg.can.max_velocity_rad_s)
    force = lk.max_remote_force or FORCE_LIMIT_PER_U_MAX * cfg.bilateral.u_max
    return Limits(speed, force, cfg.runtime.period_s)


def open_links() -> list["Link"]:
    """Links opened in this process and not closed yet (for leak checks)."""
    return [ln for ln in list(_OPEN) if not ln.closed]


class Link:
    """Shared logic of every link implementation; subclasses provide `_send` and `_close`."""

    kind = "base"
    io_thread_prefixes: tuple[str, ...] = ()     # names of the I/O threads a transport starts

    def __init__(self, cfg: Config, role: str):
        self.role = check_role(role)
        self.peer = peer_role(role)
        self.session = cfg.link.session
        self._sid = session_id(self.session)
        self._shared_clock = cfg.link.shared_clock
        self._key, self.warnings = link_security(cfg, self.exposure(cfg))
        self.authenticated = self._key is not None
        self.epoch = new_epoch()
        self.joints = cfg.joints
        self._decoder = Decoder(self.session, self.peer, self._key, remote_limits(cfg), cfg.joints)
        self._peer_epoch = 0
        self.restarts = 0           # peer restarts seen (a newer epoch of the peer)
        self.unpaired = 0           # authenticated messages not (yet) echoing this epoch
        self.hellos = 0             # the peer's start-handshake messages (no state in them)
        self.peer_authenticated = False   # a message under the key echoing this epoch came
        self._hello = Packet(0.0, 0.0, 0.0, 0.0, 0.0, 0.0) if cfg.joints == 1 else Packet(
            *(np.zeros(cfg.joints) for _ in range(6)))
        self._rejected_at_accept = dict(self._decoder.rejections)
        self._rejected_seen = self._decoder.rejected
        self.encoder = wire.Encoder(self.role, self._sid, self._key)   # this sender's messages
        incoming = RECEIVES[self.role]
        window = cfg.link.stats_window
        self._emu_args = (getattr(cfg.link, incoming), cfg.link.seed, incoming, window)
        self._emu = ChannelEmulator(*self._emu_args)
        self._lock = threading.Lock()
        self._seq = 0
        self._newest: Message | None = None
        self._newest_delivered_ns = 0
        self._newest_arrival_ns = 0
        self._newest_gap = 0
        self._srtt_ns: float | None = None
        self._arrivals: deque[tuple[Message, int, int]] = deque(maxlen=ARRIVALS_KEPT)
        self._last_echo = 0
        self._window = window
        self._reset_counters()
        self._playout_params = playout_params(cfg)
        self.playout = Playout(self._playout_params)
        self.newest_seq = -1          # of the newest message delivered so far
        self._used_epoch = 0          # the peer epoch of the samples `receive` hands out
        self.peer_restart = 0         # set by `receive` to the new epoch when the peer restarted
        self.closed = False
        _OPEN.add(self)

    def _reset_counters(self) -> None:
        self._tx = 0
        self._tx_errors = 0
        self._delivered = 0
        self._reordered = 0
        self._base_seq = None if self._newest is None else self._newest.seq  # expected: newest − base
        self._gaps = 0
        self._missing = 0
        self._gap_max = 0
        self._owd_ns: deque[float] = deque(maxlen=self._window)
        self._arrival_ns: deque[int] = deque(maxlen=self._window)   # arrival − send (shared clock)
        self._rtt_ns: deque[int] = deque(maxlen=self._window)

    def exposure(self, cfg: Config) -> str:
        """Why this link can be reached from beyond this host ("" = it cannot)."""
        return ""

    def _peer_restarted(self) -> None:
        """A newer peer epoch (under the lock): forget the old peer's state and timing. It counts
        as a restart only if the old epoch had paired (an unpaired one was a recording)."""
        if self._newest is not None:
            self.restarts += 1
        self._newest = None
        self._newest_delivered_ns = self._newest_arrival_ns = self._newest_gap = 0
        self._srtt_ns = None
        self._arrivals.clear()
        self._last_echo = 0
        self._base_seq = None
        self._delivered = self._reordered = self._gaps = self._missing = self._gap_max = 0
        # messages of the old epoch held by the emulated delay are dropped with it
        self._emu = ChannelEmulator(*self._emu_args)

    # -- the interface -------------------------------------------------------------------------

    def publish(self, packet: Packet, flags: int = 0, now_ns: int | None = None) -> int:
        """Send own state; returns its sequence number. Never blocks."""
        head = self.wire_header(now_ns)
        try:
            data = self.encoder.encode(head[0], head[1], head[2], head[3], head[4], packet, flags,
                                       head[5], head[6])
        except (TypeError, ValueError, OverflowError, struct.error) as err:
            raise LinkError(f"cannot encode state {tuple(packet)!r} flags {flags!r}: {err}") from err
        return self.send_encoded(data, head[0], head[1])

    def wire_header(self, now_ns: int | None = None) -> tuple[int, int, int, int, int, int, int]:
        """The next message's header: (seq, send_ns, echo_seq, echo_send_ns, hold_ns, epoch,
        echo_epoch), as `encoder.encode` takes them, for a caller that encodes the message
        itself (the crate's tick, `common._core.Tick`) and sends it with `send_encoded`. The
        sequence number is taken only by that send."""
        if self.closed:
            raise LinkError(f"{self.kind} link ({self.role}, session {self.session!r}) is closed")
        now = time.monotonic_ns() if now_ns is None else now_ns
        with self._lock:
            if self._emu.active:
                # only an emulated delay holds a message past the call that took it (without
                # one, what a receive or a callback took was delivered there): a tick's publish
                # has nothing to deliver then
                self._advance(now)
            m = self._newest
            if m is None:
                return (self._seq + 1, now, 0, 0, 0, self.epoch, self._peer_epoch)
            return (self._seq + 1, now, m.seq, m.send_ns, max(0, now - self._newest_delivered_ns),
                    self.epoch, self._peer_epoch)

    def send_encoded(self, data: bytes, seq: int, now_ns: int) -> int:
        """Send a message encoded with `wire_header`'s fields (`seq` its sequence number,
        `now_ns` its send time); returns `seq`."""
        self._seq = seq
        self._tx += 1
        self._send(data, now_ns)
        return seq

    def handshake(self, now_ns: int | None = None) -> bool:
        """One step of the start handshake: take what arrived, announce this process with a
        hello (no state; it echoes the peer's epoch once heard), and say whether the peer is
        authenticated. Never waits."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        with self._lock:
            self._pull(now)
            self._advance(now)
            # no loop takes them yet: left for its first `receive`, a burst of old arrivals would
            # set the playout buffer's lag to their age
            self._arrivals.clear()
        self.publish(self._hello, FLAG_SAFE | FLAG_HELLO, now)
        return self.peer_authenticated

    def newest(self, now_ns: int | None = None) -> Received | None:
        """The newest remote state delivered by now, or None before the first. Never waits."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        with self._lock:
            self._pull(now)
            self._advance(now)
            m = self._newest
            if m is None:
                return None
            return self._received(m, self._newest_delivered_ns, self._newest_gap, now)

    def drain(self, now_ns: int | None = None, newest_only: bool = False) -> list[Received]:
        """Every message that became the newest since the last call, oldest first (at most
        `ARRIVALS_KEPT`), their ages at `now_ns`; with `newest_only`, the last of them alone.
        Never waits."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        with self._lock:
            self._pull(now)
            if self._emu.active:        # an idle emulation holds nothing (`_take` delivered it)
                self._advance(now)
            held = self._arrivals
            taken = (held[-1],) if newest_only and held else held
            out = [self._received(m, due, gap, now) for m, due, gap in taken]
            held.clear()
        return out

    def receive(self, tick: int, now_ns: int | None = None) -> Received | None:
        """The remote sample to use at own loop deadline `tick`: what was delivered since the
        last call, through the playout buffer (`transport.playout`). Never waits."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        # the newest playout takes the last arrival only: make no others
        arrivals = self.drain(now, newest_only=not self._playout_params.steady)
        self.peer_restart = 0
        if arrivals:
            self.newest_seq = arrivals[-1].seq
            epoch = arrivals[-1].epoch
            if epoch != self._used_epoch:
                if self._used_epoch:    # the other side is a new process: pair from scratch
                    self.playout = Playout(self._playout_params)
                    self.peer_restart = epoch
                self._used_epoch = epoch
        return self.playout.step(tick, now, arrivals)

    def _received(self, m: Message, delivered_ns: int, gap: int, now: int) -> Received:
        if self._shared_clock:
            age_ns = now - m.send_ns
        else:
            age_ns = now - delivered_ns + (self._srtt_ns or 0.0) / 2.0
        # as the tuple it is: a NamedTuple's __new__ is a Python call (one or more a tick)
        return _new(Received, (m.packet, m.seq, m.send_ns, age_ns * 1e-9, m.flags, delivered_ns,
                               gap, m.epoch))

    def stats(self, reset: bool = False, delays: bool = True) -> dict[str, Any]:
        """Counters and measured delays since open (or the last reset). `delays=False` leaves
        out the delay percentiles (a sort of up to 3 × `link.stats_window` samples, milliseconds
        of work under the receive lock): what a control loop asks for while it runs."""
        with self._lock:
            span = self._newest.seq - self._base_seq if self._newest and self._base_seq is not None else 0
            out = {
                "kind": self.kind, "role": self.role, "session": self.session,
                "tx": self._tx, "tx_errors": self._tx_errors,
                "rx": self._decoder.accepted, "delivered": self._delivered,
                "reordered": self._reordered,
                "rejections": dict(self._decoder.rejections),
                "authenticated": self.authenticated, "epoch": self.epoch,
                "peer_epoch": self._peer_epoch, "peer_restarts": self.restarts,
                "unpaired": self.unpaired, "hellos": self.hellos,
                "peer_authenticated": self.peer_authenticated,
                "newest_seq": self._newest.seq if self._newest else 0,
                "loss": max(0.0, 1.0 - self._delivered / span) if span > 0 else 0.0,
                "gaps": self._gaps, "gap_missing": self._missing,
                "gap_mean": self._missing / self._gaps if self._gaps else 0.0,
                "gap_max": self._gap_max,
                "one_way_from": "clock" if self._shared_clock else "rtt/2",
                "held": self._emu.held,
            }
            if delays:
                out["one_way_ms"] = percentiles(self._owd_ns, 1e-6)
                # the same messages' delay before the emulated one was added (shared clock
                # only): what the network and the host took, one_way_ms minus the injection
                out["arrival_ms"] = percentiles(self._arrival_ns, 1e-6)
                out["rtt_ms"] = percentiles(self._rtt_ns, 1e-6)
                out["injected"] = self._emu.injected()
            if reset:
                self._decoder.accepted = 0
                self._decoder.rejections = dict.fromkeys(wire.REJECTION_KINDS, 0)
                self._emu.reset_stats()
                self._rejected_at_accept = dict(self._decoder.rejections)
                self.unpaired = self.hellos = 0
                self._reset_counters()
        return out

    def refusal(self, waited_s: float) -> str:
        """Why the other side is not heard although its key carries traffic: after
        `REFUSAL_AFTER_S` of nothing authenticated but messages failing the MAC (another key)
        or of wire version 1 (an older teleop), that, in one line; else ""."""
        with self._lock:
            if waited_s < REFUSAL_AFTER_S or self._decoder.accepted:
                return ""
            r = self._decoder.rejections
            if r["mac"]:
                return (f"{r['mac']} messages on the {self.peer}'s key failed authentication: "
                        f"the two sides hold different link keys (link.key_file or "
                        f"$TELEOP_LINK_KEY), or only one side has one")
            if r["version"]:
                return (f"{r['version']} messages from the {self.peer} are of another wire "
                        f"version (an older teleop): run the same version on both sides")
            if r["joints"]:
                theirs = self._decoder.peer_joints or "another number of"
                return (f"config key 'joints': the {self.peer} sends {theirs} joints, this side "
                        f"has {self.joints} ({r['joints']} messages rejected): set the same "
                        f"joints on both sides")
        return ""

    def loss_cause(self) -> str:
        """What the receiver rejected since it last accepted a message, as a clause for the
        "link lost" event ("" if nothing: the other side, or the network, went silent)."""
        with self._lock:
            now, then = self._decoder.rejections, self._rejected_at_accept
            diff = {k: now[k] - then.get(k, 0) for k in now if now[k] > then.get(k, 0)}
        if not diff:
            return ""
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(diff.items(), key=lambda kv: -kv[1]))
        return f"; {sum(diff.values())} messages rejected since the last accepted ({kinds})"

    def close(self) -> None:
        """Release the link; safe to call more than once."""
        if self.closed:
            return
        self.closed = True
        self._close()

    def __enter__(self) -> "Link":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- for implementations -------------------------------------------------------------------

    def _on_bytes(self, data: Any, arrival_ns: int) -> None:
        """One received payload (any thread): check, emulate, deliver what is due."""
        with self._lock:
            self._take(data, arrival_ns)
            self._advance(arrival_ns)

    def _take(self, data: Any, arrival_ns: int) -> None:
        """Check one payload and hand it to the emulator (under the lock)."""
        dec = self._decoder
        m = dec.decode(data)
        if m is None:
            return
        if dec.rejected != self._rejected_seen:     # the snapshot changes only with a rejection
            self._rejected_seen = dec.rejected
            self._rejected_at_accept = dict(dec.rejections)
        if m.epoch != self._peer_epoch:
            if self._peer_epoch:
                self._peer_restarted()
            self._peer_epoch = m.epoch
        if m.echo_epoch == self.epoch:
            self.peer_authenticated = True
        if m.flags & FLAG_HELLO:
            self.hellos += 1        # the peer's actuator is not on yet: nothing to deliver
            return
        emu = self._emu
        if emu.active:
            emu.offer(m.seq, arrival_ns, m)
        else:
            # nothing to hold it for: delivered on arrival, without a pass through the queue
            emu.offered += 1
            self._deliver(m, arrival_ns, arrival_ns)

    def _pull(self, now_ns: int) -> None:
        """Receive what the transport holds, stamped `now_ns` (under the lock; a transport whose
        receive is polled by the loop overrides it, one with a callback has nothing to do)."""

    def _advance(self, now_ns: int) -> None:
        """Deliver what the emulated delay held and is due by `now_ns` (under the lock)."""
        for due, arrival, m in self._emu.due(now_ns):
            self._deliver(m, due, arrival)

    def _deliver(self, m: Message, due: int, arrival: int) -> None:
        """One message leaves the emulation at `due` (under the lock): the newest state, the
        delay, round-trip and sequence statistics."""
        # the fields as locals: this runs for every message, on the loop's thread when polled
        _, _, seq, send_ns, echo_seq, echo_send_ns, hold_ns, _, _, _, echo_epoch = m
        if echo_epoch != self.epoch:
            # authentic, but the peer has not yet heard this process (or this is an old
            # recording): its echo is not ours, it pairs nothing and couples nothing
            self.unpaired += 1
            return
        self._delivered += 1
        shared = self._shared_clock
        if shared:
            self._owd_ns.append(due - send_ns)
            self._arrival_ns.append(arrival - send_ns)
        if echo_seq > self._last_echo:
            self._last_echo = echo_seq
            rtt = due - echo_send_ns - hold_ns
            if rtt >= 0:
                self._rtt_ns.append(rtt)
                if not shared:
                    self._owd_ns.append(rtt / 2.0)
                srtt = self._srtt_ns
                self._srtt_ns = rtt if srtt is None else srtt + RTT_SMOOTHING * (rtt - srtt)
        old = self._newest
        if old is None:
            gap = 0
            if self._base_seq is None:
                self._base_seq = seq - 1
        elif seq > old.seq:
            gap = seq - old.seq - 1
            if gap > 0:
                self._gaps += 1
                self._missing += gap
                if gap > self._gap_max:
                    self._gap_max = gap
            if self._base_seq is None:
                self._base_seq = seq - 1
        else:
            self._reordered += 1
            return
        self._newest, self._newest_delivered_ns = m, due
        self._newest_arrival_ns, self._newest_gap = arrival, gap
        self._arrivals.append((m, due, gap))

    def _send(self, data: bytes, now_ns: int) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        pass


# -- in-process -------------------------------------------------------------------------------

_BUSES: dict[str, dict[str, "InProcessLink"]] = {}
_BUSES_LOCK = threading.Lock()


class InProcessLink(Link):
    """One end of an in-process pair: a publish is received by the other end at once.

    The two ends of a session find each other by ``link.session`` within the process.
    """

    kind = "inproc"

    def __init__(self, cfg: Config, role: str):
        super().__init__(cfg, role)
        with _BUSES_LOCK:
            ends = _BUSES.setdefault(self.session, {})
            if role in ends:
                self.closed = True
                raise LinkError(f"inproc link: session {self.session!r} already has a {role} end "
                                f"open in this process; close it or use another link.session")
            ends[role] = self

    def _send(self, data: bytes, now_ns: int) -> None:
        other = _BUSES.get(self.session, {}).get(self.peer)
        if other is not None:
            other._on_bytes(data, now_ns)

    def receive_bytes(self, data: Any, arrival_ns: int | None = None) -> None:
        """Feed raw bytes to this end as if they came from the network (tests, replay)."""
        self._on_bytes(data, time.monotonic_ns() if arrival_ns is None else arrival_ns)

    def _close(self) -> None:
        with _BUSES_LOCK:
            ends = _BUSES.get(self.session, {})
            if ends.get(self.role) is self:
                del ends[self.role]
            if not ends:
                _BUSES.pop(self.session, None)


class LinkPair(NamedTuple):
    """Both ends of an in-process link; a context manager closing both."""
    master: InProcessLink
    slave: InProcessLink

    def __enter__(self) -> "LinkPair":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.master.close()
        self.slave.close()


def inproc_pair(cfg: Config) -> LinkPair:
    """(master end, slave end) of an in-process link."""
    m = InProcessLink(cfg, "master")
    try:
        return LinkPair(m, InProcessLink(cfg, "slave"))
    except BaseException:
        m.close()
        raise


# -- the table --------------------------------------------------------------------------------

LINK_KINDS: dict[str, str] = {
    "inproc": "transport.link:InProcessLink",
    "zenoh": "transport.zenoh_link:ZenohLink",
}


def open_link(kind: str, cfg: Config, role: str) -> Link:
    """Open the `role` end of a link of `kind` (one of `LINK_KINDS`)."""
    if kind not in LINK_KINDS:
        raise ConfigError(f"link kind {kind!r} is not one of {', '.join(LINK_KINDS)}")
    check_role(role)
    module, name = LINK_KINDS[kind].split(":")
    return getattr(importlib.import_module(module), name)(cfg, role)
