"""`[link]` (both directions of the network link and what is injected on each) and `[zenoh]`
(the session of one process): what `transport/` reads."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

from common.config.fields import fld
from common.errors import ConfigError

PLAYOUT_MODES = ("newest", "steady")


@dataclass(frozen=True)
class ChannelConfig:
    """One direction of the network link: what is injected."""
    delay_ms: float = fld(0.0, "fixed one-way delay (ms)", lo=0.0)
    jitter_ms: float = fld(0.0, "extra delay drawn uniformly in [0, jitter_ms] per packet", lo=0.0)
    loss: float = fld(0.0, "mean packet loss rate", lo=0.0, hi=1.0)
    loss_model: str = fld("bernoulli", "independent losses, or bursts (Gilbert-Elliott)",
                          choices=("bernoulli", "gilbert_elliott"))
    burst_length: float = fld(3.0, "mean loss-burst length in packets (gilbert_elliott)", lo=1.0)


LINK_ALIASES = ("delay_ms", "jitter_ms", "loss", "loss_model", "burst_length")


@dataclass(frozen=True)
class LinkConfig:
    """Both directions of the link. `link.delay_ms` etc. set both directions at once."""
    m2s: ChannelConfig = field(default_factory=ChannelConfig,
                               metadata={"doc": "master → slave"})
    s2m: ChannelConfig = field(default_factory=ChannelConfig,
                               metadata={"doc": "slave → master"})
    seed: int = fld(1, "seed of the injected delay and loss", lo=0)
    timeout_ms: float = fld(50.0, "remote state older than this (beyond any injected delay and "
                                  "jitter) puts a side in safe mode",
                            lo=0.0, lo_open=True)
    session: str = fld("default", "name of this master/slave pair; pairs with different names "
                       "share one network without crosstalk (letters, digits, '-', '_', '.')")
    shared_clock: bool = fld(True, "both sides read one CLOCK_MONOTONIC (same host): ages are "
                             "exact; false: ages are estimated from round trip / 2")
    stats_window: int = fld(60000, "most recent samples kept for the delay percentiles", lo=16)
    playout: str = fld("newest", "which remote sample a side uses: the newest, or the one at a "
                       "steady lag that follows the delay's playout_quantile (a de-jitter "
                       "buffer, transport/playout.py)", choices=PLAYOUT_MODES)
    playout_quantile: float = fld(0.99, "steady playout: the lag is this quantile of the recent "
                                  "messages' delays (the share that arrive in time)",
                                  lo=0.5, hi=0.9999)
    playout_max_ms: float = fld(20.0, "most delay the steady playout adds beyond the newest "
                                "sample (ms)", lo=0.0)
    key_file: str = fld("", "file holding the pair's message-authentication key (hex, mode "
                        "0600; `teleop keygen --out FILE`); \"\" = $TELEOP_LINK_KEY, else none")
    allow_unauthenticated: bool = fld(False, "let a side reachable from beyond loopback run "
                                      "without a key (anyone who reaches it can move its motor)")
    max_remote_speed_deg_s: float = fld(0.0, "a remote state whose velocity, or position change "
                                        "since the previous one, is beyond this is rejected "
                                        "(0 = can.max_velocity_rad_s in deg/s)", lo=0.0)
    max_remote_force: float = fld(0.0, "a remote force estimate beyond this is rejected "
                                  "(0 = twice bilateral.u_max)", lo=0.0)


ZENOH_MODES = ("peer", "client")
SCOUTING = ("auto", "on", "off")
ZENOH_RUNTIMES = ("single", "zenoh")


@dataclass(frozen=True)
class ZenohConfig:
    """The Zenoh session of one process. Empty endpoint lists and scouting auto: discover peers."""
    mode: str = fld("peer", "Zenoh session mode", choices=ZENOH_MODES)
    listen: list[str] = fld([], "endpoints this process listens on, e.g. tcp/0.0.0.0:7447")
    connect: list[str] = fld([], "endpoints this process connects to, e.g. tcp/10.0.0.2:7447")
    scouting: str = fld("auto", "multicast scouting: auto = off whenever endpoints are given",
                        choices=SCOUTING)
    config_file: str = fld("", "Zenoh JSON5 file used as the base; keys set here win (\"\" = none)")
    tls_root_ca: str = fld("", "CA certificate (PEM) that peers' certificates must chain to")
    tls_cert: str = fld("", "this process's certificate (PEM), presented when listening on tls/ "
                        "(and when connecting, with tls_mtls)")
    tls_key: str = fld("", "private key (PEM) of tls_cert")
    tls_mtls: bool = fld(False, "mutual TLS: both sides present certificates")
    tls_peer_common_name: str = fld("", "mutual TLS: the other side's certificate CN; set, Zenoh "
                                    "access control lets only that peer publish the peer's "
                                    "state key and subscribe to this side's, and denies the rest")
    lowlatency: bool = fld(False, "Zenoh lowlatency transport (qos off; both sides must agree). "
                           "It writes the socket from the loop's thread: once a frozen peer's "
                           "socket buffers are full, a publish blocks until the lease ends the "
                           "session (8 joints at 2 kHz, 10-s lease: > 13 s; `teleop bench "
                           "frozen-peer`), where the default transport drops within ~1 ms")
    connect_retry_ms: int = fld(200, "retry period while a connect endpoint is not up", lo=1)
    lease_ms: int = fld(2000, "a silent link is declared dead after this", lo=100)
    rt_priority: int = fld(0, "SCHED_FIFO priority of Zenoh's own threads (receive, send, "
                           "network), e.g. 9, just below the loop's; 0 = normal scheduling",
                           lo=0, hi=99)
    runtime: str = fld("single", "Zenoh's own threads: 'single' = one worker thread runs all of "
                       "Zenoh's runtimes (receive, send, network, accept, app), 'zenoh' = Zenoh's "
                       "defaults (a pool each); the first session in a process fixes it, and a "
                       "ZENOH_RUNTIME set in the environment wins over both",
                       choices=ZENOH_RUNTIMES)
    receive: str = fld("poll", "how remote state reaches the loop: 'callback' = zenoh-python's "
                       "callback thread decodes each sample as it arrives (takes the GIL once a "
                       "sample); 'direct' = the same callback run on Zenoh's own network thread "
                       "(no Python thread between: one wake-up less a sample); 'poll' = a "
                       "RingChannel the loop thread empties at each tick (no Python thread, no "
                       "GIL hand-off; arrival stamped at the tick)",
                       choices=("callback", "direct", "poll"))
    receive_ring: int = fld(256, "receive = 'poll': samples the ring keeps between two ticks "
                            "(older ones are dropped and counted as gaps)", lo=1)
    switch_interval_us: float = fld(100.0, "sys.setswitchinterval while a link is open, so the "
                                    "receive thread gets the GIL quickly (0 = leave Python's)",
                                    lo=0.0)


def expand_aliases(data: dict) -> dict:
    """`link.delay_ms` (and jitter_ms, loss, burst_length) set both directions."""
    link = data.get("link")
    if isinstance(link, dict):
        for alias in LINK_ALIASES:
            if alias in link:
                v = link.pop(alias)
                for d in ("m2s", "s2m"):
                    ch = link.setdefault(d, {})
                    if isinstance(ch, dict):
                        ch.setdefault(alias, v)
    return data


SESSION_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")
ENDPOINT_RE = re.compile(r"(tcp|udp|tls|quic|ws|unixsock-stream)/\S+")


def check_link(cfg: Any) -> None:
    """Session name and Zenoh settings; file existence is checked when a link opens."""
    if not SESSION_RE.fullmatch(cfg.link.session):
        raise ConfigError(f"config key 'link.session': {cfg.link.session!r} is not a session name "
                          f"(1-64 letters, digits, '-', '_' or '.')")
    z = cfg.zenoh
    for name in ("listen", "connect"):
        for ep in getattr(z, name):
            if not isinstance(ep, str) or not ENDPOINT_RE.fullmatch(ep):
                raise ConfigError(f"config key 'zenoh.{name}': {ep!r} is not a Zenoh endpoint "
                                  f"(expected e.g. tcp/127.0.0.1:7447)")
    if z.scouting == "off" and not (z.listen or z.connect or z.config_file):
        raise ConfigError("config key 'zenoh.scouting': 'off' with no zenoh.listen or "
                          "zenoh.connect endpoint leaves nothing to connect to")
    if z.mode == "client" and z.listen:
        raise ConfigError(f"config key 'zenoh.listen': a client does not listen, got {z.listen!r}"
                          f" (use zenoh.mode = \"peer\" or drop the endpoints)")
    if any(ep.startswith("tls/") for ep in z.listen) or (z.tls_mtls and z.connect):
        for key in ("tls_cert", "tls_key"):
            if not getattr(z, key):
                raise ConfigError(f"config key 'zenoh.{key}' is needed to listen on tls/ "
                                  f"(or to connect with zenoh.tls_mtls)")
    if any(ep.startswith("tls/") for ep in z.connect) or z.tls_mtls:
        if not z.tls_root_ca:
            raise ConfigError("config key 'zenoh.tls_root_ca' is needed to connect to tls/ "
                              "endpoints (or for zenoh.tls_mtls)")
    if z.tls_peer_common_name and not z.tls_mtls:
        raise ConfigError(f"config key 'zenoh.tls_peer_common_name': "
                          f"{z.tls_peer_common_name!r} needs zenoh.tls_mtls = true (the peer's "
                          f"certificate names it)")
    if bool(z.tls_cert) != bool(z.tls_key):
        raise ConfigError("config keys 'zenoh.tls_cert' and 'zenoh.tls_key' go together: "
                          f"got tls_cert={z.tls_cert!r}, tls_key={z.tls_key!r}")
