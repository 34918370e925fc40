"""Real Zenoh sessions between real processes on loopback (explicit endpoints, no scouting)."""

import shutil
import subprocess
from pathlib import Path

import pytest

from common.packet import Packet
from common.config import load_config
from common.errors import ConfigError, LinkError
from link_support import children, no_leaks  # noqa: F401  (fixtures)
from transport.ports import free_port
from transport.link import open_link
from transport.zenoh_link import zenoh_config

pytestmark = pytest.mark.system

ROOT = Path(__file__).resolve().parents[1]
TICKS = "1500"
WAIT_S = "15"


def ep(proto, port, host="127.0.0.1"):
    return f'["{proto}/{host}:{port}"]'


def peer_args(role, session, listen=None, connect=None, tag=1, expect=1, ticks=TICKS,
              wait_s=WAIT_S, extra=()):
    # link_peer's values are functions of seq, not physics: no plausibility bounds
    sets = [f'link.session="{session}"', 'zenoh.scouting="off"',
            "link.max_remote_speed_deg_s=1e300", "link.max_remote_force=1e300"]
    if listen:
        sets.append(f"zenoh.listen={listen}")
    if connect:
        sets.append(f"zenoh.connect={connect}")
    return (role, ticks, wait_s, str(tag), str(expect), *sets, *extra)


def check_pair(m, s):
    for side in (m, s):
        assert side["mismatches"] == 0
        assert side["first_seq"] is not None
        assert side["newest_seq"] > side["first_seq"]      # the remote's sequence advanced
        assert side["distinct"] > 100
        assert side["stats"]["rx"] > 0


def exchange(children, receive: str) -> tuple[dict, dict]:
    port = free_port()
    mode = (f'zenoh.receive="{receive}"',)
    m = children.start("link_peer.py", *peer_args("master", "pair-a", listen=ep("tcp", port),
                                                  extra=mode))
    s = children.start("link_peer.py", *peer_args("slave", "pair-a", connect=ep("tcp", port),
                                                  extra=mode))
    return children.result(m), children.result(s)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("receive", ["callback", "poll"])
def test_two_processes_exchange_state(children, receive):
    rm, rs = exchange(children, receive)
    check_pair(rm, rs)
    for side in (rm, rs):
        assert sum(side["stats"]["rejections"].values()) == 0
        assert side["stats"]["rtt_ms"]["n"] > 0


@pytest.mark.timeout(120)
@pytest.mark.parametrize("receive", ["callback", "poll"])
# judged against the clock: a receiver that a loaded host stalls loses what came meanwhile (26 %
# beside two busy loops, in poll mode)
@pytest.mark.realtime
def test_nearly_every_message_is_delivered(children, receive):
    rm, rs = exchange(children, receive)
    for side in (rm, rs):
        assert side["stats"]["loss"] < 0.2, side["stats"]


@pytest.mark.timeout(120)
def test_a_stranger_without_the_key_is_rejected_and_counted(children):
    """Forged (another key), garbage and replayed messages on both roles' keys at 1 kHz: every
    one that arrives is rejected and counted by kind, none is accepted, the genuine exchange
    goes on."""
    pm, ps = free_port(), free_port()
    # the peers outlast the stranger's start-up (seconds on a loaded machine) and its 1.5 s
    m = children.start("link_peer.py", *peer_args("master", "pair-g", listen=ep("tcp", pm),
                                                  ticks="9000"))
    s = children.start("link_peer.py", *peer_args("slave", "pair-g", listen=ep("tcp", ps),
                                                  connect=ep("tcp", pm), ticks="9000"))
    g = children.start("link_forger.py", "pair-g", "1.5", f"tcp/127.0.0.1:{pm}",
                       f"tcp/127.0.0.1:{ps}")
    rm, rs, rg = children.result(m), children.result(s), children.result(g)
    check_pair(rm, rs)
    for side, sender in ((rm, "slave"), (rs, "master")):
        sent, rej = rg["sent"][sender], side["stats"]["rejections"]
        assert sent["forged"] > 1000
        # each kind is refused as that kind; how many reach the peer is the host's (a stalled
        # peer's receive ring drops the oldest, discovery on a loaded host loses the first few)
        for kind, by in (("mac", "forged"), ("size", "garbage"), ("stale", "replay")):
            assert sent[by] // 2 < rej[kind] <= sent[by], (kind, rej, sent)
        assert sum(rej.values()) == rej["mac"] + rej["size"] + rej["stale"]
        # nothing forged was accepted: the huge sequence numbers never became the newest
        assert side["newest_seq"] < 10**6 and side["mismatches"] == 0


def make_certs(d, name):
    """A CA and a cert for localhost/127.0.0.1 signed by it, in directory d."""
    d.mkdir()
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    run = lambda *a: subprocess.run(["openssl", *a], cwd=d, check=True, capture_output=True,
                                    timeout=30)
    run("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
        "-subj", f"/CN={name} test CA", "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    run("req", *ec, "-keyout", "peer.key", "-out", "peer.csr", "-subj", "/CN=localhost")
    (d / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    run("x509", "-req", "-in", "peer.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
        "-CAcreateserial", "-out", "peer.pem", "-days", "2", "-extfile", "ext.cnf")
    return {k: str(d / f) for k, f in (("ca", "ca.pem"), ("cert", "peer.pem"),
                                        ("key", "peer.key"))}


def tls_sets(certs, listen=False, mtls=False, ca=None):
    out = [f'zenoh.tls_root_ca="{ca or certs["ca"]}"']
    if listen or mtls:
        out += [f'zenoh.tls_cert="{certs["cert"]}"', f'zenoh.tls_key="{certs["key"]}"']
    if mtls:
        out.append("zenoh.tls_mtls=true")
    return tuple(out)


needs_openssl = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


@needs_openssl
@pytest.mark.timeout(150)
@pytest.mark.parametrize("mtls", [False, True], ids=["tls", "mtls"])
def test_tls_link_and_a_peer_without_the_ca(children, tmp_path, mtls):
    good, other = make_certs(tmp_path / "good", "good"), make_certs(tmp_path / "other", "other")
    port = free_port()
    m = children.start("link_peer.py", *peer_args(
        "master", "pair-t", listen=ep("tls", port), extra=tls_sets(good, listen=True, mtls=mtls)))
    s = children.start("link_peer.py", *peer_args(
        "slave", "pair-t", connect=ep("tls", port, "localhost"),
        extra=tls_sets(good, mtls=mtls)))
    # same session and role as the good slave, but without the right CA: with TLS it trusts
    # only the other CA (so it rejects the master); with mTLS it trusts the right CA but
    # presents a certificate of the other CA (so the master rejects it). Its values carry tag
    # 2, so the master would notice a single accepted message.
    bad_sets = tls_sets(other, mtls=True, ca=good["ca"]) if mtls else tls_sets(other)
    bad = children.start("link_peer.py", *peer_args(
        "slave", "pair-t", connect=ep("tls", port, "localhost"), tag=2, ticks="800",
        wait_s="0", extra=bad_sets))
    rm, rs, rb = children.result(m), children.result(s), children.result(bad)
    check_pair(rm, rs)
    assert rb["stats"]["rx"] == 0 and rb["first_seq"] is None


def test_config_errors_are_one_line(tmp_path):
    cfg = load_config(None, ['zenoh.listen=["tls/127.0.0.1:1"]',
                             f'zenoh.tls_cert="{tmp_path}/nope.pem"',
                             f'zenoh.tls_key="{tmp_path}/nope.key"'])
    with pytest.raises(ConfigError, match=r"'zenoh.tls_cert': file '.*nope.pem' not found"):
        open_link("zenoh", cfg, "master")
    bad = tmp_path / "bad.json5"
    bad.write_text("{mode: ")
    with pytest.raises(ConfigError) as err:
        zenoh_config(load_config(None, [f'zenoh.config_file="{bad}"']).zenoh)
    assert "zenoh.config_file" in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ConfigError, match="zenoh.tls_root_ca"):
        load_config(None, ['zenoh.connect=["tls/localhost:1"]'])
    with pytest.raises(ConfigError, match="not a Zenoh endpoint"):
        load_config(None, ['zenoh.connect=["localhost:7447"]'])


def test_port_in_use_is_a_link_error():
    port = free_port()
    sets = [f"zenoh.listen={ep('tcp', port)}", 'link.session="busy"']
    with open_link("zenoh", load_config(None, sets), "master") as a:
        with pytest.raises(LinkError, match="cannot open the Zenoh session"):
            open_link("zenoh", load_config(None, sets), "slave")
        a.publish(Packet(0.0, 0.0, 0.0))
        assert a.newest() is None


def pair_certs(d):
    """deploy/make-certs.sh's CA and pair, and an intruder's certificate from the same CA."""
    subprocess.run(["bash", str(ROOT / "deploy" / "make-certs.sh"), str(d), "127.0.0.1",
                    "localhost", "2"], check=True, capture_output=True, timeout=60)
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    run = lambda *a: subprocess.run(["openssl", *a], cwd=d, check=True, capture_output=True,
                                    timeout=30)
    run("req", *ec, "-keyout", "intruder.key", "-out", "intruder.csr", "-subj", "/CN=teleop-intruder")
    (d / "intruder.ext").write_text("subjectAltName=DNS:localhost\n")
    run("x509", "-req", "-in", "intruder.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
        "-CAcreateserial", "-out", "intruder.pem", "-days", "2", "-extfile", "intruder.ext")
    return {n: {"ca": str(d / "ca.pem"), "cert": str(d / f"{n}.pem"), "key": str(d / f"{n}.key")}
            for n in ("master", "slave", "intruder")}


@needs_openssl
@pytest.mark.timeout(150)
def test_access_control_admits_only_the_peer_named_by_its_certificate(children, tmp_path):
    certs = pair_certs(tmp_path / "certs")
    port = free_port()
    acl = lambda cn: (f'zenoh.tls_peer_common_name="{cn}"',)
    m = children.start("link_peer.py", *peer_args(
        "master", "pair-acl", listen=ep("tls", port),
        extra=tls_sets(certs["master"], listen=True, mtls=True) + acl("teleop-slave")))
    s = children.start("link_peer.py", *peer_args(
        "slave", "pair-acl", connect=ep("tls", port), extra=tls_sets(certs["slave"], mtls=True)
        + acl("teleop-master")))
    # the same CA signed it and it holds the link key: only the access control keeps it out.
    # Its values carry tag 2, so the master would notice a single accepted message.
    bad = children.start("link_peer.py", *peer_args(
        "slave", "pair-acl", connect=ep("tls", port), tag=2, ticks="800", wait_s="0",
        extra=tls_sets(certs["intruder"], mtls=True) + acl("teleop-master")))
    rm, rs, rb = children.result(m), children.result(s), children.result(bad)
    check_pair(rm, rs)
    assert rm["mismatches"] == 0 and rm["stats"]["peer_restarts"] == 0
    assert rb["stats"]["rx"] == 0 and rb["first_seq"] is None


THREADS_OF_A_SESSION = r"""
import json, os, sys, time
from common.config import load_config
from transport.link import open_link
from transport.ports import free_port
from transport.zenoh_link import ZENOH_THREAD_PREFIXES
from common.runtime.cpu import thread_cpu_s
port = free_port()
ep = f'["tcp/127.0.0.1:{port}"]'
sets = ['zenoh.scouting="off"', 'link.session="rt"', f'zenoh.runtime="{sys.argv[1]}"']
with open_link("zenoh", load_config(None, [*sets, f"zenoh.listen={ep}"]), "master") as m, \
        open_link("zenoh", load_config(None, [*sets, f"zenoh.connect={ep}"]), "slave") as s:
    time.sleep(1.0)
    names = [name for name, _ in thread_cpu_s().values()]
print(json.dumps({"env": os.environ.get("ZENOH_RUNTIME"),
                  "zenoh": sorted(n for n in names if n.startswith(ZENOH_THREAD_PREFIXES))}))
"""


def session_threads(runtime, env_runtime=None, marked=False):
    import json
    import os
    import sys
    from transport.zenoh_link import RUNTIME_MARK
    env = {k: v for k, v in os.environ.items() if k not in ("ZENOH_RUNTIME", RUNTIME_MARK)}
    if env_runtime is not None:
        env["ZENOH_RUNTIME"] = env_runtime
    if marked:
        env[RUNTIME_MARK] = "single"
    out = subprocess.run([sys.executable, "-c", THREADS_OF_A_SESSION, runtime], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.timeout(120)
def test_the_single_runtime_runs_zenoh_on_one_worker_and_the_users_choice_wins():
    from transport.zenoh_link import SINGLE_RUNTIME
    single = session_threads("single")
    assert single["env"] == SINGLE_RUNTIME
    busy = [n for n in single["zenoh"] if not n.startswith("rx-")]
    assert single["zenoh"] and not busy, single          # no tx-, net-, acc-, app- pools
    pools = session_threads("zenoh")
    assert pools["env"] is None
    assert any(n.startswith("tx-") for n in pools["zenoh"]), pools
    # inherited from a parent that chose 'single': a child asking for 'zenoh' gets Zenoh's pools
    inherited = session_threads("zenoh", env_runtime=SINGLE_RUNTIME, marked=True)
    assert inherited["env"] is None and any(n.startswith("tx-") for n in inherited["zenoh"])
    # the user's own ZENOH_RUNTIME is left alone, even when it is the single one
    own = "(tx: (worker_threads: 2))"
    users = session_threads("single", env_runtime=own)
    assert users["env"] == own and sum(n.startswith("tx-") for n in users["zenoh"]) == 2, users
    users_single = session_threads("zenoh", env_runtime=SINGLE_RUNTIME)
    assert users_single["env"] == SINGLE_RUNTIME
    assert not [n for n in users_single["zenoh"] if not n.startswith("rx-")], users_single
