"""`teleop bench frozen-peer` between two real processes: a peer stopped with SIGSTOP."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.system

ROOT = Path(__file__).resolve().parents[1]


def frozen(*args):
    out = subprocess.run([sys.executable, "-m", "common.cli.main", "bench", "frozen-peer",
                          "--json", *args], cwd=ROOT, capture_output=True, text=True, timeout=90)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout)


@pytest.mark.timeout(120)
def test_the_queued_transport_keeps_publishing_and_the_lease_drops_the_frozen_peer():
    r = frozen("--seconds", "2", "--lease-ms", "500")
    assert r["blocked"] is False and r["peer_dropped"] is True
    assert r["published"] > 100 and r["options"]["lease_ms"] == 500


@pytest.mark.timeout(120)
# judged against the clock: the buffers fill within the 8-s window only at the rate asked for;
# beside two busy loops the publisher ran too slowly to fill them
@pytest.mark.realtime
def test_the_lowlatency_transport_blocks_a_publish_once_a_frozen_peers_buffers_are_full():
    # 8 joints at 4 kHz (~1.9 MB/s) fill loopback's socket buffers in a few seconds, long before
    # a 30-s lease ends the session: the publish does not return, the watchdog reports it
    r = frozen("--seconds", "8", "--joints", "8", "--rate", "4000", "--lowlatency",
               "--lease-ms", "30000", "--watchdog-s", "2")
    assert r["blocked"] is True and r["published"] > 100


def test_bad_options_are_one_line_errors():
    out = subprocess.run([sys.executable, "-m", "common.cli.main", "bench", "frozen-peer",
                          "--rate", "0"], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip() == "teleop: error: bench frozen-peer --rate: 0.0 must be in 1-5000 Hz"


def _children_of(pid):
    import os
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = open(f"/proc/{d}/stat").read()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid:
            out.append((int(d), fields[0]))
    return out


@pytest.mark.timeout(120)
def test_a_stopped_child_does_not_outlive_a_killed_master():
    import signal
    import time
    p = subprocess.Popen([sys.executable, "-m", "common.cli.main", "bench", "frozen-peer",
                          "--seconds", "30"], cwd=ROOT, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 60
        stopped = []
        while time.monotonic() < end and not stopped:
            stopped = [c for c, state in _children_of(p.pid) if state == "T"]
            time.sleep(0.1)
        assert stopped, "the child was never stopped"
        p.send_signal(signal.SIGKILL)
        p.wait()
        end = time.monotonic() + 20
        while time.monotonic() < end and Path(f"/proc/{stopped[0]}").exists():
            time.sleep(0.1)
        assert not Path(f"/proc/{stopped[0]}").exists(), "the stopped child outlived its master"
    finally:
        p.kill()
        p.wait()
