"""deploy/teleop@.service as systemd would run it: its ExecStart line itself, for both roles, on
a drop-in directory per instance holding the network file, the motor file and the identified
file (deploy/README.md's layout), the link key installed as the README installs it, and
simulated DM-J4310 drives (`python -m sim.drives.pair`) on udp_multicast. (`systemd-analyze
verify` of the unit: tests/test_deploy.py.)

What a test host cannot be is one more drop-in file, as an operator would add one: the bus
(udp_multicast in place of can0), loopback endpoints, a short run, and the host-stall timeouts
a loaded 2-core host needs (tests/test_deploy_pairs.py says why each)."""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from common.config import load_config
from common.log.mcaplog import read_log
from common.motors.cli_identify import fragment
from runtime_support import free_port
from sim.drives.pair import kill_group, start_drives, stop_process, unique_bus
from transport.auth import write_key

pytestmark = [pytest.mark.system, pytest.mark.timeout(180)]

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
UNIT = DEPLOY / "teleop@.service"
# this joint as `teleop can identify` would find it (a DM-J4310 with a little load: other figures
# than the motor file's own [identified], so that the run shows which file won); the drives
# below run that plant
J, B, FC = 0.0021, 0.012, 0.018


def exec_start(role: str, etc: Path, var: Path) -> list[str]:
    """The unit's ExecStart for instance `role`, with its fixed paths moved under the test's."""
    line = next(ln for ln in UNIT.read_text().splitlines() if ln.startswith("ExecStart="))
    line = (line[len("ExecStart="):].replace("%i", role)
            .replace("/opt/teleop/.venv/bin/teleop", str(Path(sys.executable).with_name("teleop")))
            .replace("/etc/teleop", str(etc)).replace("/var/lib/teleop", str(var)))
    return shlex.split(line)


def install_key(tmp: Path, etc: Path) -> Path:
    """deploy/README.md's key step, without the owner (the test runs as one user)."""
    made = tmp / "link.key"
    write_key(str(made))                                         # teleop keygen --out link.key
    dest = etc / "link.key"
    subprocess.run(["install", "-m", "0600", str(made), str(dest)], check=True, timeout=10)
    return dest


def drop_ins(role: str, etc: Path, var: Path, key: Path, port: int, group: str, bus_port: int
             ) -> Path:
    d = etc / f"{role}.d"
    d.mkdir(parents=True)
    net = (DEPLOY / f"{role}-plain-tcp.toml").read_text()
    net = (net.replace("192.0.2.10:7447", f"127.0.0.1:{port}")
           .replace("/etc/teleop/link.key", str(key)).replace("/var/lib/teleop", str(var)))
    (d / "10-network.toml").write_text(net)
    shutil.copy(DEPLOY / f"{role}-can-dm4310.toml", d / "20-motor.toml")
    cfg = load_config([d / "10-network.toml", d / "20-motor.toml"])
    rep = {"inertia_kg_m2": J, "damping_nm_s_rad": B, "coulomb_nm": FC, "fit_rms": 1e-4,
           "windows": 70, "reply_delay_ms": 0.5}
    (d / "30-identified.toml").write_text(fragment(rep, cfg.can, f"{role} (simulated drive)"))
    (d / "90-this-host.toml").write_text("\n".join([
        "[can]", 'interface = "udp_multicast"', f'channel = "{group}"',
        f'bus_options = ["port={bus_port + (1 if role == "slave" else 0)}"]',
        "watchdog_timeout_s = 0.5", "reply_timeout_s = 0.05", "max_missed_replies = 200",
        "drive_timeout_ms = 0.0",
        "[runtime]", "duration_s = 2.0", "wait_for_peer_s = 40.0", "rt_priority = 10",
        "[zenoh]", 'receive = "poll"', "rt_priority = 9", ""]))
    return d


def test_can0_comes_up_at_1_mbit_with_a_restart_after_bus_off():
    """systemd-networkd's keys (systemd.network(5), systemd.link(5)); no tool checks a .network
    file without applying it, so its sections and keys are read back here."""
    import configparser
    net = configparser.ConfigParser()
    net.optionxform = str
    net.read(DEPLOY / "80-can0.network")
    assert net["Match"]["Name"] == "can0"
    assert net["CAN"]["BitRate"] == "1M" and net["CAN"]["RestartSec"] == "100ms"
    link = configparser.ConfigParser()
    link.optionxform = str
    link.read(DEPLOY / "80-can0.link")
    assert link["Match"]["OriginalName"] == "can0"
    assert int(link["Link"]["TransmitQueueLength"]) >= 1000
    # the motor files' bus is that one
    for f in DEPLOY.glob("*-can-dm4310.toml"):
        assert load_config(f).can.channel == "can0"


def test_the_units_exec_start_runs_each_side_on_its_three_files(tmp_path):
    etc, var = tmp_path / "etc" / "teleop", tmp_path / "var" / "lib" / "teleop"
    etc.mkdir(parents=True)
    (var / "logs").mkdir(parents=True)          # StateDirectory=teleop teleop/logs
    key = install_key(tmp_path, etc)
    group, bus_port = unique_bus()
    port = free_port()
    dirs = {r: drop_ins(r, etc, var, key, port, group, bus_port) for r in ("master", "slave")}
    procs: list[subprocess.Popen] = []
    try:
        drives = start_drives(
            "mit", group, bus_port,
            ['can.interface="udp_multicast"', f"can.sim.inertia_kg_m2={J}",
             f"can.sim.damping_nm_s_rad={B}", f"can.sim.coulomb_nm={FC}",
             "can.sim.timeout_s=0.6", "can.sim.rt_priority=11", "can.sim.reply_latency_s=0",
             'can.sim.registers="config"'],             # drives set up as the file says
            {}, 60, procs, tmp_path / "drives.txt",
            configs={r: str(dirs[r] / "20-motor.toml") for r in dirs})
        sides = {}
        for role in ("slave", "master"):
            err = open(tmp_path / f"{role}.txt", "w")
            sides[role] = subprocess.Popen(exec_start(role, etc, var), stdout=err,
                                           stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                           cwd=var, start_new_session=True)
            procs.append(sides[role])
            err.close()
        rcs = {r: p.wait(90) for r, p in sides.items()}
        stop_process(drives)
    finally:
        for p in procs:
            if p.poll() is None:
                kill_group(p)
    out = {r: (tmp_path / f"{r}.txt").read_text() for r in sides}
    assert rcs == {"master": 0, "slave": 0}, out
    for role, d in dirs.items():
        assert "Traceback" not in out[role]
        summary = json.loads((var / f"{role}-summary.json").read_text())   # the unit's --summary
        log = read_log(summary["log"])
        assert Path(summary["log"]).parent == var / "logs"  # log_dir
        cfg = {k: json.loads(v) for k, v in log.metadata["config"].items()}
        # each of the three files is in the run: the network's session and endpoint, the
        # motor's drive, the identified model and the gains derived from it
        assert cfg["link.session"] == "lab-pair-1" and cfg["link.key_file"] == str(key)
        assert f"127.0.0.1:{port}" in json.dumps(cfg["zenoh.listen"] + cfg["zenoh.connect"])
        assert cfg["actuator.kind"] == "mit" and cfg["can.profile"] == "dm-j4310"
        assert load_config(d / "20-motor.toml").identified.inertia_kg_m2 != J
        assert cfg["identified.inertia_kg_m2"] == J and cfg["gains.derive"] == "identified"
        c = load_config(sorted(d.glob("*.toml")))
        assert cfg["nominal.mass"] == pytest.approx(J / (c.can.torque_nm_per_unit
                                                         * c.can.position_deg_per_rad))
        kinds = [e["kind"] for _, e in log.messages[f"/{role}/events"]]
        assert "coupled" in kinds and kinds[-1] == "disabled", kinds
        assert summary["actuator"]["enabled"] is False
        # its stderr (the journal under systemd): the events, no status line
        assert f"{role}: coupled" in out[role] and " | gain " not in out[role]


def test_a_config_directory_is_its_toml_files_in_name_order(tmp_path, capsys):
    from common.cli.main import main
    d = tmp_path / "master.d"
    d.mkdir()
    assert main(["config", "show", "--config", str(d)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "without *.toml files" in err[0] and str(d) in err[0], err
    (d / "20-motor.toml").write_text("[runtime]\nduration_s = 5.0\n")
    (d / "10-network.toml").write_text("[runtime]\nduration_s = 3.0\nlinger_s = 0.1\n")
    (d / "notes.txt").write_text("[runtime]\nduration_s = 9.0\n")          # not a .toml: skipped
    assert main(["config", "show", "--json", "--config", str(d)]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["runtime.duration_s"] == {"value": 5.0, "source": f"file {d / '20-motor.toml'}"}
    assert shown["runtime.linger_s"]["source"] == f"file {d / '10-network.toml'}"
