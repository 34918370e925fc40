"""deploy/: every config loads, the router and client configs carry a real pair, the unit checks.

The configs hold placeholder addresses (RFC 5737, 192.0.2.x); the tests substitute loopback
addresses in the files' text, so what runs is the files' own structure.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from common.config import load_config
from common.log.mcaplog import read_log
from runtime_support import Sides, events, free_port
from transport.auth import write_key

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
ALL_TOMLS = sorted(DEPLOY.glob("*.toml"))
# the two-host pair configs; the CAN ones describe a motor on one host (`-can-` in the name)
TOMLS = [p for p in ALL_TOMLS if "-can-" not in p.name]
MASTER_ADDR, ROUTER_ADDR = "192.0.2.10", "192.0.2.30"
PORT = 7447
DEFAULTS = ("master.toml", "slave.toml")

pytestmark = [pytest.mark.system, pytest.mark.timeout(120)]


def substituted(src: Path, dst_dir: Path, addr: str, port: int) -> Path:
    dst = dst_dir / src.name
    text = src.read_text()
    for placeholder in (MASTER_ADDR, ROUTER_ADDR):
        text = text.replace(f"{placeholder}:{PORT}", f"{addr}:{port}")
    dst.write_text(text)
    return dst


def test_the_expected_files_are_there():
    names = {p.name for p in DEPLOY.iterdir()}
    assert {"master.toml", "slave.toml", "master-plain-tcp.toml", "slave-plain-tcp.toml",
            "master-client.toml", "slave-client.toml", "zenoh-router.json5", "teleop@.service",
            "netns-pair.sh", "make-certs.sh", "README.md"} <= names
    assert not {"master-tls.toml", "slave-tls.toml"} & names      # TLS is the default's now


@pytest.mark.parametrize("path", ALL_TOMLS, ids=lambda p: p.name)
def test_every_deploy_config_loads(path):
    cfg = load_config(path)
    assert cfg.actuator.kind in ("sim", "mit", "odrive")


@pytest.mark.parametrize("path", TOMLS, ids=lambda p: p.name)
def test_every_config_loads_for_two_hosts(path, tmp_path):
    cfg = load_config(path)
    assert cfg.link.shared_clock is False
    assert cfg.zenoh.scouting == "off"
    assert cfg.link.session == "lab-pair-1"
    role = path.name.split("-")[0].split(".")[0]
    eps = list(cfg.zenoh.listen) + list(cfg.zenoh.connect)
    assert len(eps) == 1 and eps[0].endswith(f":{PORT}")
    if role == "master" and cfg.zenoh.mode == "peer":
        assert cfg.zenoh.listen and not cfg.zenoh.connect
    else:
        assert cfg.zenoh.connect and not cfg.zenoh.listen
    assert cfg.link.key_file and not cfg.link.allow_unauthenticated    # two hosts: a key
    if path.name in DEFAULTS:       # two hosts by default: mutual TLS with access control
        assert eps[0].startswith("tls/") and cfg.zenoh.tls_mtls and cfg.zenoh.tls_root_ca
        assert cfg.zenoh.tls_cert and cfg.zenoh.tls_key and cfg.zenoh.tls_peer_common_name
    if "plain-tcp" in path.name:
        assert eps[0].startswith("tcp/") and not cfg.zenoh.tls_root_ca
    sub = load_config(substituted(path, tmp_path, "10.77.0.1", 7500))
    assert [e.split("/", 1)[1] for e in list(sub.zenoh.listen) + list(sub.zenoh.connect)] == \
        ["10.77.0.1:7500"]


def test_master_and_slave_configs_agree():
    for a, b in (("master", "slave"), ("master-plain-tcp", "slave-plain-tcp")):
        m, s = load_config(DEPLOY / f"{a}.toml"), load_config(DEPLOY / f"{b}.toml")
        assert m.link == s.link and m.zenoh.lowlatency == s.zenoh.lowlatency
        assert m.zenoh.listen == s.zenoh.connect
        assert m.runtime.duration_s == s.runtime.duration_s


def test_router_config_is_a_valid_zenoh_router_config():
    import zenoh
    conf = zenoh.Config.from_file(str(DEPLOY / "zenoh-router.json5"))
    assert json.loads(conf.get_json("mode")) == "router"
    assert json.loads(conf.get_json("listen/endpoints")) == [f"tcp/{ROUTER_ADDR}:{PORT}"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


ROUTER = """
import signal, sys, zenoh
signal.alarm(60)                      # bounded, whatever happens to the test
with zenoh.open(zenoh.Config.from_file(sys.argv[1])):
    print("up", flush=True)
    sys.stdin.read()                  # until the test closes our stdin
"""


def test_pair_through_a_router_with_the_client_configs(tmp_path):
    port = free_port()
    router_conf = substituted(DEPLOY / "zenoh-router.json5", tmp_path, "127.0.0.1", port)
    router = subprocess.Popen([sys.executable, "-c", ROUTER, str(router_conf)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    sides = Sides(tmp_path)
    try:
        assert router.stdout.readline().strip() == "up"
        key = tmp_path / "link.key"             # the configs name /etc/teleop/link.key
        write_key(str(key))
        sets = ["runtime.duration_s=1.0", "runtime.wait_for_peer_s=15", "runtime.rt_priority=0",
                f'link.key_file="{key}"']
        for role in ("master", "slave"):
            sides.start(role, *sets, config=substituted(DEPLOY / f"{role}-client.toml", tmp_path,
                                                        "127.0.0.1", port))
        for role in ("master", "slave"):
            assert sides.wait(role, 30) == 0, sides.stderr(role)
            log = read_log(sides.log(role))
            assert log.complete
            assert "coupled" in [e["kind"] for e in events(log, role)]
            cfg = json.loads(log.attachments["config.json"])
            assert cfg["zenoh"]["mode"] == "client"
    finally:
        sides.cleanup()
        router.stdin.close()
        try:
            router.wait(10)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait(5)


UNIT = DEPLOY / "teleop@.service"


def test_unit_has_restart_policy_rt_limits_and_paths():
    text = UNIT.read_text()
    for line in ("Restart=on-failure", "LimitRTPRIO=", "LimitMEMLOCK=infinity",
                 "WorkingDirectory=/var/lib/teleop", "KillSignal=SIGTERM",
                 "RestartPreventExitStatus=2"):
        assert line in text, line
    exec_start = next(ln for ln in text.splitlines() if ln.startswith("ExecStart="))
    # the drop-in directory: network, motor and identified files (tests/test_deploy_unit.py)
    assert " %i " in exec_start and "--config /etc/teleop/%i.d " in exec_start
    assert "RestartPreventExitStatus=2 3" in text        # a motor fault waits for a person


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_unit_passes_systemd_analyze_verify(tmp_path):
    teleop = Path(sys.executable).with_name("teleop")
    (tmp_path / UNIT.name).write_text(
        UNIT.read_text().replace("/opt/teleop/.venv/bin/teleop", str(teleop)))
    p = subprocess.run(["systemd-analyze", "verify", str(tmp_path / "teleop@master.service")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stderr.strip() == "", p.stderr


def test_netns_script_is_valid_bash_with_strict_mode():
    text = (DEPLOY / "netns-pair.sh").read_text()
    assert "set -euo pipefail" in text and "trap cleanup EXIT" in text and "timeout" in text
    subprocess.run(["bash", "-n", str(DEPLOY / "netns-pair.sh")], check=True, timeout=10)


def test_make_certs_makes_a_ca_and_a_certificate_per_side(tmp_path):
    out = tmp_path / "tls"
    subprocess.run(["bash", str(DEPLOY / "make-certs.sh"), str(out), "10.1.0.1", "slave.lab",
                    "2"], check=True, capture_output=True, timeout=60)
    for side, san in (("master", "IP Address:10.1.0.1"), ("slave", "DNS:slave.lab")):
        assert (out / f"{side}.key").stat().st_mode & 0o077 == 0
        text = subprocess.run(["openssl", "x509", "-in", str(out / f"{side}.pem"), "-noout",
                               "-subject", "-ext", "subjectAltName"], capture_output=True,
                              text=True, timeout=30, check=True).stdout
        assert f"CN = teleop-{side}" in text and san in text
        subprocess.run(["openssl", "verify", "-CAfile", str(out / "ca.pem"),
                        str(out / f"{side}.pem")], check=True, capture_output=True, timeout=30)
    bad = subprocess.run(["bash", str(DEPLOY / "make-certs.sh"), str(out)], capture_output=True,
                         text=True, timeout=30)
    assert bad.returncode == 2 and "usage" in bad.stderr


def test_the_tls_configs_name_each_other_for_access_control():
    m, s = load_config(DEPLOY / "master.toml"), load_config(DEPLOY / "slave.toml")
    assert (m.zenoh.tls_peer_common_name, s.zenoh.tls_peer_common_name) == \
        ("teleop-slave", "teleop-master")
    assert m.zenoh.tls_mtls and s.zenoh.tls_mtls
# -- real-motor files: one master and one slave file per supported motor family ---------------

FAMILIES = ("dm4310", "ak80-6", "odrive")


def motor_file(role: str, family: str) -> Path:
    return DEPLOY / f"{role}-can-{family}.toml"


@pytest.mark.parametrize("family", FAMILIES)
def test_motor_files_compose_with_the_network_file(family):
    from common.config import load_layers
    for role in ("master", "slave"):
        net, motor = DEPLOY / f"{role}.toml", motor_file(role, family)
        cfg, src = load_layers([net, motor])
        assert cfg.actuator.kind == ("odrive" if family == "odrive" else "mit")
        assert src["actuator.kind"] == f"file {motor}"            # the motor file wins
        assert cfg.link.shared_clock is False and cfg.zenoh.scouting == "off"
        assert src["link.shared_clock"] == f"file {net}"
        # a motor file holds only the motor's keys: nothing of the network
        assert not any(k.startswith(("link.", "zenoh.")) and s == f"file {motor}"
                       for k, s in src.items())
    m, s = (load_config([DEPLOY / f"{r}.toml", motor_file(r, family)]).can
            for r in ("master", "slave"))
    # the two sides' force and position units must be the same for the coupling to mean anything
    for key in ("torque_nm_per_unit", "position_deg_per_rad", "max_torque_nm", "profile",
                "p_max_rad", "v_max_rad_s", "t_max_nm"):
        assert getattr(m, key) == getattr(s, key), key


@pytest.mark.timeout(60)
@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("role", ["master", "slave"])
def test_each_motor_file_passes_can_check_on_a_simulated_drive(capsys, role, family):
    """The shipped file as it is, only the bus substituted: its ranges match the simulated
    drive's registers (built from the same file, as after `teleop can regs --write`), its bounds
    let a check pass."""
    import uuid
    from common.cli.main import main
    from sim.drives.host import make_sim_can_motor
    files = [DEPLOY / f"{role}.toml", motor_file(role, family)]
    bus = ['can.interface="virtual"', f'can.channel="deploy-{uuid.uuid4().hex[:8]}"']
    # a loaded test host stalls threads for tens of ms: not what this test is about
    # (the drive's own timeout too: 50 ms in the DM files, which one such stall trips)
    lenient = ["can.watchdog_timeout_s=2.0", "can.reply_timeout_s=0.05",
               "can.max_missed_replies=200", "can.drive_timeout_ms=500"]
    # the drive's joint is the one the file describes ([identified]: inertia and friction),
    # whose damping bounds how far a torque held through a stall carries it
    ident = load_config(files).identified
    cfg = load_config(files, [*bus, f"can.sim.inertia_kg_m2={ident.inertia_kg_m2}",
                              f"can.sim.damping_nm_s_rad={ident.damping_nm_s_rad}",
                              f"can.sim.coulomb_nm={ident.coulomb_nm}",
                              "can.sim.timeout_s=0.5", 'can.sim.registers="config"'])
    with make_sim_can_motor(cfg.actuator.kind, cfg):
        rc = main(["can", "check", "--yes", "--json", *sum((["--config", str(f)] for f in files), []),
                   *sum((["--set", s] for s in [*bus, *lenient]), [])])
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0, json.dumps(rep)
    if family == "dm4310":
        assert rep["registers"]["VMAX"] == 10.0 and rep["registers"]["TMAX"] == 4.0


def test_a_default_file_without_its_certificates_or_key_is_one_line(tmp_path):
    """deploy/master.toml and slave.toml as shipped name /etc/teleop files: each missing one is
    a one-line error naming it and what makes it, before any motor or network is touched."""
    from conftest import teleop_cmd
    key = tmp_path / "link.key"
    write_key(str(key))
    for role in ("master", "slave"):
        cfg = load_config(DEPLOY / f"{role}.toml")
        if Path(cfg.link.key_file).exists() or Path(cfg.zenoh.tls_root_ca).exists():
            pytest.skip("this machine has the deploy files installed")
        for sets, names in (([], (cfg.link.key_file, "link.key_file", "teleop keygen")),
                            ([f'link.key_file="{key}"'],
                             (cfg.zenoh.tls_root_ca, "zenoh.tls_root_ca", "deploy/make-certs.sh"))):
            r = subprocess.run([*teleop_cmd(), role, "--config", str(DEPLOY / f"{role}.toml"),
                                *sum((["--set", x] for x in sets), []),
                                "--set", "runtime.rt_priority=0", "--set", "runtime.lock_memory=false",
                                "--set", f'runtime.log_dir="{tmp_path}"'],
                               capture_output=True, text=True, timeout=60)
            lines = [ln for ln in r.stderr.splitlines() if ln.startswith("teleop: error:")]
            assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
            assert all(n in lines[0] for n in names), lines[0]
