"""Why a TLS connection to the other side is refused, named within seconds.

Zenoh retries a ``tls/`` connect endpoint whose handshake fails without telling the
application (not even at ``RUST_LOG=debug``), so a side that trusts the wrong CA, or whose
certificate the listener refuses, would only learn after ``runtime.wait_for_peer_s`` that the
other side "was not heard". `TlsProbe` performs the same handshake with Python's ``ssl`` (the
same CA, certificate and key from ``[zenoh]``, host name checked as Zenoh does) from a thread
of its own, once a second until one succeeds or is refused, and keeps the one-line reason;
`transport.zenoh_link.ZenohLink.refusal` reports it to the waiting runtime. A port that is not
up yet is not a refusal: the other side may start later.
"""

from __future__ import annotations

import socket
import ssl
import threading

from common.config import ZenohConfig

PROBE_PERIOD_S = 1.0
PROBE_TRIES = 60            # a minute of tries at most, then the thread ends
CONNECT_TIMEOUT_S = 1.0
ALERT_WAIT_S = 0.3          # TLS 1.3: a refused client certificate arrives just after the handshake


def split_endpoint(ep: str) -> tuple[str, int]:
    rest = ep.split("/", 1)[1].split("#", 1)[0].split("?", 1)[0]
    host, port = rest.rsplit(":", 1)
    return host.strip("[]"), int(port)


def handshake(z: ZenohConfig, host: str, port: int) -> tuple[bool, str]:
    """(done, problem): done once the handshake succeeded or was refused; problem is the
    refusal in one line, "" if it succeeded or the port is not up (then not done)."""
    where = f"{host}:{port}"
    try:
        ctx = ssl.create_default_context(cafile=z.tls_root_ca or None)
        if z.tls_mtls and z.tls_cert:
            ctx.load_cert_chain(z.tls_cert, z.tls_key)
    except (OSError, ssl.SSLError) as err:
        return True, (f"config keys 'zenoh.tls_root_ca' / 'zenoh.tls_cert' / 'zenoh.tls_key': "
                      f"cannot load them ({err})")
    try:
        raw = socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S)
    except OSError:
        return False, ""
    try:
        with ctx.wrap_socket(raw, server_hostname=host) as tls:
            tls.settimeout(ALERT_WAIT_S)
            try:
                if tls.recv(1) == b"":
                    return True, (f"the TLS listener at {where} closed the connection right after "
                                  f"the handshake: it refused this side's certificate (check "
                                  f"zenoh.tls_cert, zenoh.tls_key and zenoh.tls_mtls)")
            except (socket.timeout, TimeoutError):
                pass
            except ssl.SSLError as err:
                return True, (f"the TLS listener at {where} refused this side's certificate "
                              f"({err.reason or err}); check zenoh.tls_cert, zenoh.tls_key and "
                              f"zenoh.tls_mtls, and that the listener trusts its CA")
    except ssl.SSLCertVerificationError as err:
        return True, (f"TLS handshake with {where} refused: its certificate is not trusted "
                      f"({err.verify_message}); check zenoh.tls_root_ca = {z.tls_root_ca!r}")
    except ssl.SSLError as err:
        return True, (f"TLS handshake with {where} refused ({err.reason or err}); check "
                      f"zenoh.tls_root_ca, zenoh.tls_cert, zenoh.tls_key and zenoh.tls_mtls")
    except OSError:
        return False, ""
    finally:
        raw.close()
    return True, ""


class TlsProbe:
    """Probes each ``tls/`` connect endpoint from a daemon thread; `problem` is the first
    refusal seen ("" while none)."""

    def __init__(self, z: ZenohConfig):
        self.problem = ""
        self._targets = [split_endpoint(ep) for ep in z.connect if ep.startswith("tls/")]
        self._z = z
        self._stop = threading.Event()
        self._thread = None
        if self._targets:
            self._thread = threading.Thread(target=self._run, name="tls-probe", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        pending = list(self._targets)
        for _ in range(PROBE_TRIES):
            for target in list(pending):
                done, problem = handshake(self._z, *target)
                if problem:
                    self.problem = problem
                    return
                if done:
                    pending.remove(target)
            if not pending or self._stop.wait(PROBE_PERIOD_S):
                return

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=CONNECT_TIMEOUT_S + ALERT_WAIT_S + 1.0)
