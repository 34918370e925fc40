"""deploy/netns-pair.sh: master and slave in two network namespaces ("two hosts") over a veth pair,
over mutual TLS with Zenoh access control: the default deploy/master.toml and slave.toml, as the
script runs them, with certificates from deploy/make-certs.sh.

Runs only as root (it creates namespaces). Both namespaces share one kernel, so the logs' log
times are one CLOCK_MONOTONIC: that is used here as the truth against which the two-host
estimates (ages from RTT/2 with link.shared_clock = false, the log clock offset) are checked.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

from common.log.mcaplog import read_log
from sim.logs.metrics import clock_offset, pair_metrics

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "deploy" / "netns-pair.sh"
DURATION_S = 6.0
RUN_TIMEOUT_S = 90
TIMEOUT_MS = 50.0                  # link.timeout_ms of deploy/*.toml
MAX_AGE_P50_MS = 5.0               # a veth hop on one machine: about a period, not more
MAX_AGE_ERROR_MS = 0.5             # RTT/2 age estimate against the shared clock, median
MAX_OFFSET_MS = 1.0                # estimated log clock offset; the truth is 0
MAX_SAFE_FRACTION = 0.05           # of the experiment's ticks

pytestmark = [pytest.mark.system, pytest.mark.root, pytest.mark.timeout(150)]
needs_root = pytest.mark.skipif(os.geteuid() != 0,
                                reason="creates network namespaces: needs root (CI runs as root)")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    if os.geteuid() != 0:
        pytest.skip("creates network namespaces: needs root (CI runs as root)")
    out = tmp_path_factory.mktemp("netns")
    # the script's default: the mutual-TLS configs with their access control, what two real
    # hosts run by default
    p = subprocess.Popen(["bash", str(SCRIPT), "-d", str(DURATION_S), "-o", str(out), "-p", "7447",
                          "--set", "runtime.rt_priority=10"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        stdout, stderr = p.communicate(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGTERM)       # the script's trap removes the namespaces
        stdout, stderr = p.communicate(timeout=30)
        pytest.fail(f"netns-pair.sh did not finish within {RUN_TIMEOUT_S} s: {stdout} {stderr}")
    ns = re.search(r"master in (teleop-m-\d+) .* slave in (teleop-s-\d+)", stdout)
    assert p.returncode == 0, f"{stdout}\n{stderr}"
    assert ns, stdout
    return {"out": out, "stdout": stdout, "ns": ns.groups(),
            "master": read_log(out / "master.mcap"), "slave": read_log(out / "slave.mcap")}


def ticks(log, role):
    a = log.arrays(f"/{role}/tick")
    w = (a["t_s"] >= 0) & (a["t_s"] < DURATION_S)
    return a, w


@needs_root
def test_namespaces_are_removed(run):
    left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10).stdout
    for ns in run["ns"]:
        assert ns not in left
    assert f"logs {run['out']}/master.mcap {run['out']}/slave.mcap" in run["stdout"]


@needs_root
def test_both_coupled_and_stopped_cleanly(run):
    for role in ("master", "slave"):
        log = run[role]
        assert log.complete
        kinds = [e["kind"] for _, e in log.messages[f"/{role}/events"]]
        assert "coupled" in kinds and kinds[-1] == "disabled"
        a, w = ticks(log, role)
        # coupled in the experiment; how much of it is judged in realtime (a stalled host
        # times the link out, and safe mode then catches it: counted, not hidden)
        assert (a["phase"][w] == 2).any()
        cfg = json.loads(log.attachments["config.json"])
        assert cfg["link"]["shared_clock"] is False and cfg["zenoh"]["scouting"] == "off"
        summary = json.loads(log.metadata["summary"]["json"])
        assert summary["link"]["one_way_from"] == "rtt/2"
        assert summary["stop_reason"] in ("experiment done", "the other side stopped")


@needs_root
def test_metadata_names_two_hosts_on_one_kernel(run):
    m, s = run["master"].metadata["run"], run["slave"].metadata["run"]
    assert (m["host"], s["host"]) == run["ns"]
    assert m["role"] == "master" and s["role"] == "slave"
    assert re.fullmatch(r"[0-9a-f-]{36}", m["boot_id"]) and m["boot_id"] == s["boot_id"]
    cfg = json.loads(run["master"].attachments["config.json"])
    assert cfg["zenoh"]["listen"] == ["tls/10.77.0.1:7447"]
    assert cfg["zenoh"]["tls_mtls"] and cfg["zenoh"]["tls_peer_common_name"] == "teleop-slave"
    assert json.loads(run["slave"].attachments["config.json"])["zenoh"]["connect"] == \
        ["tls/10.77.0.1:7447"]


@needs_root
# judged against the clock: a stall longer than link.timeout_ms puts a side in safe mode
@pytest.mark.realtime
def test_coupled_nearly_all_the_time(run):
    for role in ("master", "slave"):
        a, w = ticks(run[role], role)
        assert np.isin(a["phase"][w], (1, 2)).mean() > 1 - MAX_SAFE_FRACTION, role
        assert (a["phase"][w] == 3).mean() < MAX_SAFE_FRACTION, role


@needs_root
# judged against the clock: a sample's age and the clocks' offset in ms
@pytest.mark.realtime
def test_remote_values_arrive_and_ages_are_small_and_right(run):
    for role, peer in (("master", "slave"), ("slave", "master")):
        a, w = ticks(run[role], role)
        sent, _ = ticks(run[peer], peer)
        rseq = a["remote_seq"][w]
        assert (np.diff(rseq) >= 0).all()
        # nearly one new remote value per tick over the window
        assert rseq[-1] - rseq[0] >= 0.9 * w.sum()
        # the values used are the ones the other side sent with that sequence number
        # (by the sequence number each tick published: the start handshake's hellos came first)
        by_seq = {int(q): i for i, q in enumerate(sent["tx_seq"])}
        idx = [by_seq[int(q)] for q in rseq]
        np.testing.assert_array_equal(a["remote_x1"][w], sent["x1"][idx])
        age_ms = a["remote_age_s"][w] * 1e3
        assert np.isfinite(age_ms).all()
        assert np.percentile(age_ms, 50) < MAX_AGE_P50_MS
        assert np.percentile(age_ms, 90) < TIMEOUT_MS
        # the RTT/2 estimate against the true age (log time − the sender's log time, one clock)
        true_ms = (a["log_time_ns"][w] - sent["log_time_ns"][idx]) * 1e-6
        assert abs(np.median(age_ms - true_ms)) < MAX_AGE_ERROR_MS


@needs_root
# judged against the clock: a sample's age and the clocks' offset in ms
@pytest.mark.realtime
def test_pair_metrics_across_alignments(run):
    paths = [str(run["out"] / "master.mcap"), str(run["out"] / "slave.mcap")]
    off = clock_offset(run["master"], run["slave"])
    assert abs(off["offset_ms"]) < MAX_OFFSET_MS
    res = {al: pair_metrics(paths, 0.001, DURATION_S, align=al)
           for al in ("auto", "seq", "experiment")}
    assert res["auto"]["align"] == "clock"          # one boot id: the exact alignment
    for al, r in res.items():
        m = r["metrics"]
        assert m["stable"], al
        assert all(math.isfinite(m[k]) for k in ("rms_sync_error_deg", "max_resultant_force",
                                                 "force_estimation_error_rms")), al
        assert len(r["traces"]["t"]) > 0.9 * DURATION_S / 0.001
    # the two-host alignment (estimated offset) agrees with the exact one
    a, b = res["auto"]["metrics"], res["seq"]["metrics"]
    assert b["rms_sync_error_deg"] == pytest.approx(a["rms_sync_error_deg"], rel=0.3)
    # each side's force-estimation error comes from its own samples: no alignment moves it
    for r in res.values():
        assert r["metrics"]["force_estimation_error_rms"] == a["force_estimation_error_rms"]


def test_non_root_gets_one_line_error(tmp_path):
    if os.geteuid() != 0:
        p = subprocess.run(["bash", str(SCRIPT), "-o", str(tmp_path)], capture_output=True,
                           text=True, timeout=30)
    else:
        # root runs the script as nobody. A clone only its owner can read (root's home, umask
        # 077) is closed to nobody, so nobody runs a copy in a directory open to all, from there
        with tempfile.TemporaryDirectory() as d:
            os.chmod(d, 0o755)
            script = Path(d) / SCRIPT.name
            shutil.copyfile(SCRIPT, script)
            script.chmod(0o644)
            p = subprocess.run(["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups",
                                "bash", str(script), "-o", str(Path(d) / "out")],
                               capture_output=True, text=True, timeout=30, cwd=d)
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and "must run as root" in p.stderr
    assert p.stdout == ""


def test_bad_arguments_are_one_line(tmp_path):
    p = subprocess.run(["bash", str(SCRIPT), "--frobnicate"], capture_output=True, text=True,
                       timeout=30)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "--frobnicate" in p.stderr
