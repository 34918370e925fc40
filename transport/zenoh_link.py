"""The link over Zenoh: one session per process, one publisher, one subscriber.

Publisher: ``express=True`` (no batching), ``Priority.REAL_TIME``, ``CongestionControl.DROP``
(stale state is useless, and BLOCK could stall the control thread behind a hung peer).

Subscriber (``zenoh.receive = "callback"``): a callback that decodes into the lock-protected
newest slot of `Link` and counts every message, so loss and gap statistics see all of them; it does the latest-value job of a
``RingChannel(1)`` without losing the counts. The callback runs on zenoh-python's own (non-daemon)
thread, which keeps the interpreter alive until the session closes (STACK-NOTES §1.7): every
link closes its session in `close`, and links still open at interpreter shutdown are closed from
a ``threading._register_atexit`` hook, which runs before non-daemon threads are joined.

With ``zenoh.receive = "poll"`` (the default) the subscriber is a
``RingChannel(zenoh.receive_ring)`` instead, emptied by the loop thread itself at each `newest()`/`drain()` (STACK-NOTES §0: "read the newest
remote state with RingChannel(1).try_recv(), never waiting inside the tick"): no Python receive
thread, so no GIL hand-off per sample; arrival is stamped at the tick that takes it, so a
delivery counts from the first tick after it arrived (identical for injected delays that are whole
periods; RTT and two-host ages read up to one period longer). Gaps still show in the sequence
numbers, so loss statistics see what the ring dropped.

While a link is open, ``sys.setswitchinterval`` is lowered to ``zenoh.switch_interval_us`` so the
receive thread gets the GIL within that time even if the control thread is busy (§1.7: a
CPU-bound thread otherwise adds up to the default 5 ms).
"""

from __future__ import annotations

import json
import os
import re
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from common.config import Config, ZenohConfig
from common.errors import ConfigError, LinkError

from transport.auth import exposure
from transport.keys import peer_role, state_key
from transport.tls_probe import TlsProbe
from transport.link import Link

ZENOH_THREAD_PREFIXES = ("rx-", "tx-", "net-", "acc-", "app-")   # zenoh's runtimes, as named in 1.x

_ACTIVE: list["ZenohLink"] = []
_ACTIVE_LOCK = threading.Lock()
_SAVED_SWITCH: list[float] = []
_HOOKED = False


def _one_line(err: BaseException) -> str:
    text = re.sub(r"\s+at /\S+:\d+\.?\s*$", "", str(err))
    return " ".join(text.split())


def _check_file(key: str, path: str) -> str:
    if path and not Path(path).is_file():
        # the deploy configs name certificates no one has made yet: say how to make them
        how = ("; make the CA and the certificates with deploy/make-certs.sh OUT_DIR "
               "MASTER_ADDRESS SLAVE_ADDRESS and copy them there (deploy/README.md)"
               if key.startswith("tls_") else "")
        raise ConfigError(f"config key 'zenoh.{key}': file {path!r} not found{how}")
    return path


def zenoh_config(z: ZenohConfig) -> zenoh.Config:
    """The zenoh.Config of a process from its [zenoh] section (files are checked here)."""
    for key in ("config_file", "tls_root_ca", "tls_cert", "tls_key"):
        _check_file(key, getattr(z, key))
    try:
        conf = zenoh.Config.from_file(z.config_file) if z.config_file else zenoh.Config()
    except zenoh.ZError as err:
        raise ConfigError(f"config key 'zenoh.config_file': {z.config_file!r} is not a valid "
                          f"Zenoh configuration: {_one_line(err)}") from err

    def put(key: str, value: Any) -> None:
        try:
            conf.insert_json5(key, json.dumps(value))
        except zenoh.ZError as err:
            raise ConfigError(f"Zenoh configuration key {key!r} = {value!r} rejected: "
                              f"{_one_line(err)}") from err

    put("mode", z.mode)
    if z.listen:
        put("listen/endpoints", list(z.listen))
    if z.connect:
        put("connect/endpoints", list(z.connect))
        put("connect/retry", {"period_init_ms": z.connect_retry_ms,
                              "period_max_ms": z.connect_retry_ms,
                              "period_increase_factor": 1.0})
    scouting = z.scouting
    if scouting == "auto":
        scouting = "off" if (z.listen or z.connect) else "on"
    put("scouting/multicast/enabled", scouting == "on")
    if scouting == "off":
        put("scouting/gossip/enabled", False)
    put("transport/link/tx/lease", z.lease_ms)
    if z.lowlatency:
        put("transport/unicast/lowlatency", True)
        put("transport/unicast/qos/enabled", False)
    if z.tls_root_ca:
        put("transport/link/tls/root_ca_certificate", z.tls_root_ca)
    if z.tls_cert:
        put("transport/link/tls/listen_certificate", z.tls_cert)
        put("transport/link/tls/listen_private_key", z.tls_key)
        if z.tls_mtls:
            put("transport/link/tls/connect_certificate", z.tls_cert)
            put("transport/link/tls/connect_private_key", z.tls_key)
    if z.tls_mtls:
        put("transport/link/tls/enable_mtls", True)
    return conf


# Zenoh's runtime pools, as ZENOH_RUNTIME spells them (commons/zenoh-runtime): one worker thread
# that every other pool hands its work over to
SINGLE_RUNTIME = ("(rx: (worker_threads: 1), tx: (handover: rx), net: (handover: rx), "
                  "acc: (handover: rx), app: (handover: rx))")


RUNTIME_MARK = "TELEOP_ZENOH_RUNTIME"     # set beside ZENOH_RUNTIME when teleop chose it
_RUNTIME_FIXED: list[bool] = []            # a session has been opened in this process


def use_runtime(runtime: str) -> None:
    """Choose Zenoh's thread pools (`zenoh.runtime`) before this process's first session: Zenoh
    reads ZENOH_RUNTIME once, when a session first needs its runtime, so a later session shares
    the first one's, and the environment is not touched again. A ZENOH_RUNTIME the user set is
    left alone; one a teleop parent set (marked by RUNTIME_MARK) follows this process's choice."""
    if _RUNTIME_FIXED:
        return
    _RUNTIME_FIXED.append(True)
    ours = os.environ.get(RUNTIME_MARK) == "single"
    if "ZENOH_RUNTIME" in os.environ and not ours:
        return
    if runtime == "single":
        os.environ["ZENOH_RUNTIME"] = SINGLE_RUNTIME
        os.environ[RUNTIME_MARK] = "single"
    elif ours:
        os.environ.pop("ZENOH_RUNTIME", None)
        os.environ.pop(RUNTIME_MARK, None)


def access_control(session: str, role: str, peer_cn: str) -> dict[str, Any]:
    """Zenoh access control of one side: only the peer whose certificate CN is `peer_cn` may
    publish the peer role's state key and subscribe to this side's; this side publishes and
    subscribes to that peer only; everything else, from anyone, is denied."""
    own, peer = state_key(session, role), state_key(session, peer_role(role))
    rule = lambda rid, msg, flow, key: {"id": rid, "messages": [msg], "flows": [flow],
                                        "permission": "allow", "key_exprs": [key]}
    rules = [rule("peer state in", "put", "ingress", peer),
             rule("peer subscribes to ours", "declare_subscriber", "ingress", own),
             rule("our state out", "put", "egress", own),
             rule("we subscribe to the peer's", "declare_subscriber", "egress", peer)]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [{"id": "peer", "cert_common_names": [peer_cn]}],
            "policies": [{"id": "pair", "rules": [r["id"] for r in rules], "subjects": ["peer"]}]}


def _close_all_at_exit() -> None:
    with _ACTIVE_LOCK:
        links = list(_ACTIVE)
    for ln in links:
        ln.close()


def _register(link: "ZenohLink", switch_interval_us: float) -> None:
    global _HOOKED
    with _ACTIVE_LOCK:
        if not _ACTIVE and switch_interval_us > 0.0:
            _SAVED_SWITCH.append(sys.getswitchinterval())
            sys.setswitchinterval(switch_interval_us * 1e-6)
        _ACTIVE.append(link)
        if not _HOOKED:
            hook = getattr(threading, "_register_atexit", None)
            if hook is not None:
                hook(_close_all_at_exit)
            _HOOKED = True


def _unregister(link: "ZenohLink") -> None:
    with _ACTIVE_LOCK:
        if link in _ACTIVE:
            _ACTIVE.remove(link)
        if not _ACTIVE and _SAVED_SWITCH:
            sys.setswitchinterval(_SAVED_SWITCH.pop())


def open_sessions() -> int:
    """Zenoh links of this process still open (for leak checks)."""
    with _ACTIVE_LOCK:
        return len(_ACTIVE)


class ZenohLink(Link):
    """One side of the link over a Zenoh session of its own."""

    kind = "zenoh"
    io_thread_prefixes = ZENOH_THREAD_PREFIXES

    def __init__(self, cfg: Config, role: str):
        super().__init__(cfg, role)
        self._session = self._pub = self._sub = None
        self._probe: TlsProbe | None = None
        z = cfg.zenoh
        self._poll = False
        self._ring = z.receive_ring
        try:
            conf = zenoh_config(z)
            if z.tls_peer_common_name:
                acl = access_control(self.session, self.role, z.tls_peer_common_name)
                try:
                    conf.insert_json5("access_control", json.dumps(acl))
                except zenoh.ZError as err:
                    raise ConfigError(f"config key 'zenoh.tls_peer_common_name': Zenoh rejected "
                                      f"the access control: {_one_line(err)}") from err
            tx_key, rx_key = state_key(self.session, self.role), state_key(self.session, self.peer)
        except BaseException:
            self.closed = True
            raise
        use_runtime(z.runtime)
        try:
            self._session = zenoh.open(conf)
        except zenoh.ZError as err:
            self.closed = True
            raise LinkError(f"cannot open the Zenoh session ({z.mode}, listen {z.listen}, "
                            f"connect {z.connect}): {_one_line(err)}") from err
        _register(self, z.switch_interval_us)
        self._probe = TlsProbe(z)
        try:
            self._pub = self._session.declare_publisher(
                tx_key, express=True, priority=zenoh.Priority.REAL_TIME,
                congestion_control=zenoh.CongestionControl.DROP)
            self._poll = z.receive == "poll"
            self._sub = self._session.declare_subscriber(rx_key, self._handler(z))
        except zenoh.ZError as err:
            self.close()
            raise LinkError(f"cannot declare Zenoh publisher/subscriber on {tx_key!r}/"
                            f"{rx_key!r}: {_one_line(err)}") from err

    def exposure(self, cfg: Config) -> str:
        return exposure(cfg.zenoh)

    def refusal(self, waited_s: float) -> str:
        """A refused TLS handshake (`transport.tls_probe`) first, then what `Link` sees."""
        if self._probe is not None and self._probe.problem and not self._decoder.accepted:
            return self._probe.problem
        return super().refusal(waited_s)
    def _handler(self, z: ZenohConfig) -> Any:
        """The subscriber's handler for `zenoh.receive`."""
        if z.receive == "poll":
            return zenoh.handlers.RingChannel(z.receive_ring)
        if z.receive == "direct":
            # run by the network thread that read the sample: no hop to a Python thread
            return zenoh.handlers.Callback(self._on_sample, indirect=False)
        return self._on_sample

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._on_bytes(sample.payload.to_bytes(), time.monotonic_ns())

    def _pull(self, now_ns: int) -> None:
        if not self._poll or self._sub is None:
            return
        try_recv, take = self._sub.try_recv, self._take
        for _ in range(self._ring):          # bounded: at most what the ring can hold
            sample = try_recv()
            if sample is None:
                return
            take(sample.payload.to_bytes(), now_ns)

    def _send(self, data: bytes, now_ns: int) -> None:
        try:
            self._pub.put(data)
        except zenoh.ZError:
            self._tx_errors += 1

    def peers(self) -> int:
        """Sessions this one is connected to (a quick health check, not for the loop)."""
        if self._session is None or self.closed:
            return 0
        info = self._session.info
        return len(list(info.peers_zid())) + len(list(info.routers_zid()))

    def _close(self) -> None:
        if self._probe is not None:
            self._probe.close()
        try:
            for ent in (self._sub, self._pub):
                if ent is not None:
                    try:
                        ent.undeclare()
                    except zenoh.ZError:
                        pass
            if self._session is not None:
                self._session.close()
        finally:
            self._sub = self._pub = self._session = None
            _unregister(self)
