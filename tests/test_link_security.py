"""A trustworthy link between real `teleop master` / `teleop slave` processes over Zenoh:

(a) a stranger without the key (tests/link_forger.py), connected to both sides, publishes
    forged messages on both roles' keys at 1 kHz, and garbage, replays of this run and of a
    recording of an earlier run of the same pair at 250 Hz each: every one is rejected and counted by kind, the pair
    never leaves coupling, and every remote state either side used is one the other really sent;
(b) `kill -9` of either side and a restart with the same configuration: the survivor takes the
    new process as a restarted peer, both are coupled again within link.timeout_ms +
    runtime.ramp_s + 100 ms of the new process's first tick (its log), and neither is coupled
    alone for longer than one ramp;
(c) the ways a side must refuse to start, or stop waiting, with one line and exit 2: no key
    while reachable beyond loopback, a key file open to others, another key on the other side,
    a period at or beyond the link timeout. None of them enables the actuator.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common.log.mcaplog import read_log
from runtime_support import Sides, events, free_port, wait_for_event
from transport.auth import KEY_ENV, new_key_text, parse_key, write_key

pytestmark = [pytest.mark.system, pytest.mark.timeout(150)]

HERE = Path(__file__).parent
TIMEOUT_MS = 50.0
RAMP_S = 0.2
MARGIN_S = 0.1               # the allowance beyond timeout + ramp
FORGE_S = 2.0


@pytest.fixture
def sides(tmp_path):
    s = Sides(tmp_path)
    yield s
    s.cleanup()


def common_sets(session: str, duration_s: float) -> list[str]:
    return [f"link.session={session}", f"link.timeout_ms={TIMEOUT_MS}", f"runtime.ramp_s={RAMP_S}",
            f"runtime.duration_s={duration_s}", "runtime.wait_for_peer_s=20",
            "runtime.rt_priority=0", "zenoh.connect_retry_ms=20"]


def ep(port: int) -> str:
    return f'"tcp/127.0.0.1:{port}"'


def forger(tmp: Path, session: str, seconds: float, ports: list[int], *extra: str
           ) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(HERE / "link_forger.py"), session, str(seconds),
                             *extra, *[f"tcp/127.0.0.1:{p}" for p in ports]],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=HERE.parent)


def forger_result(p: subprocess.Popen) -> dict:
    try:
        out, err = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()
        raise AssertionError("the forger did not end") from None
    assert p.returncode == 0, err[-2000:]
    return json.loads(out.strip().splitlines()[-1])


def summary(sides: Sides, name: str) -> dict:
    return json.loads((sides.tmp / f"{name}-summary.json").read_text())


def start_pair(sides: Sides, session: str, duration_s: float, prefix: str = "",
               timeout_ms: float = TIMEOUT_MS) -> list[int]:
    pm, ps = free_port(), free_port()
    sets = [*common_sets(session, duration_s), f"link.timeout_ms={timeout_ms}"]
    sides.start("master", *sets, f"zenoh.listen=[{ep(pm)}]", name=prefix + "master")
    # the slave listens too, so the stranger reaches it directly
    sides.start("slave", *sets, f"zenoh.listen=[{ep(ps)}]", f"zenoh.connect=[{ep(pm)}]",
                name=prefix + "slave")
    return [pm, ps]


def genuine_only(used: dict, sent: dict) -> int:
    """How many remote states a side used that the other side did not send as such."""
    bad = 0
    for seq, x1 in used.items():
        if sent.get(seq) != x1:
            bad += 1
    return bad


def ticks(log, role: str) -> list[dict]:
    return [r for _, r in log.messages.get(f"/{role}/tick", [])]


def test_a_stranger_and_replays_move_nothing(sides, tmp_path):
    session = "forge-test"
    rec = tmp_path / "recorded.jsonl"
    # an earlier run of the same pair (same key), which the stranger records
    # (a run long enough for a stranger slow to start on a loaded host; stopped once it has
    # recorded, by the stop a user gives, SIGTERM)
    ports = start_pair(sides, session, 20.0, prefix="early-")
    for role in ("master", "slave"):
        wait_for_event(sides, f"early-{role}", role, lambda e: e["kind"] == "coupled", 30)
    got = forger_result(forger(tmp_path, session, 0.5, ports, "--record", str(rec)))
    # both sides' traffic (2000 messages a second at speed; 280 in 0.5 s in a slow spell of
    # this VM): enough to replay
    assert got["recorded"] > 100
    sides.procs["early-master"].send_signal(signal.SIGTERM)
    for role in ("master", "slave"):
        assert sides.wait(f"early-{role}", 30) == 0, sides.stderr(f"early-{role}")

    # a timeout well beyond the stalls of a loaded shared machine: a safe spell here is the
    # stranger's doing (the lock-out of the issue lasted the rest of the run)
    ports = start_pair(sides, session, 6.0, timeout_ms=500.0)
    for role in ("master", "slave"):
        wait_for_event(sides, role, role, lambda e: e["kind"] == "coupled", 30)
    sent = forger_result(forger(tmp_path, session, FORGE_S, ports, "--replay", str(rec)))["sent"]
    for role in ("master", "slave"):
        assert sides.wait(role, 60) == 0, sides.stderr(role)

    logs = {r: read_log(sides.log(r)) for r in ("master", "slave")}
    for role, sender in (("master", "slave"), ("slave", "master")):
        s = summary(sides, role)
        rej, n = s["link"]["rejections"], sent[sender]
        assert n["forged"] >= 0.5 * FORGE_S * 1000, n
        # each kind is counted as its own; the counts equal what arrived (exactly what was sent
        # at the link level, tests/test_link_zenoh.py: here four loaded processes share two
        # CPUs and the stranger's first or last milliseconds may not reach a side)
        for kind, what in (("mac", "forged"), ("size", "garbage"), ("stale", "replay"),
                           ("epoch", "old")):
            assert 0.9 * n[what] <= rej[kind] <= n[what], (kind, rej, n)
        assert sum(rej.values()) == rej["mac"] + rej["size"] + rej["stale"] + rej["epoch"]
        kinds = [e["kind"] for e in events(logs[role], role)]
        # coupled once, never in safe mode, never a restart: the stranger changed nothing
        assert kinds.count("coupled") == 1 and "safe" not in kinds, kinds
        assert "peer restarted" not in kinds and s["link"]["peer_restarts"] == 0
        assert s["stop_reason"] in ("experiment done", "the other side stopped")
        # every remote state this side used is one the other side logged as sent
        used = {r["remote_seq"]: r["remote_x1"] for r in ticks(logs[role], role)
                if r["remote_seq"] >= 0}
        mine = {r["tx_seq"]: r["x1"] for r in ticks(logs[sender], sender)}
        # (a thousand states or more: a loaded host's loops may take a fresh one at only a
        # third of their ticks, 1805 in a 6-s run once)
        assert len(used) > 1000 and genuine_only(used, mine) == 0


def first_log_time(log, topic: str) -> int:
    return min(t for t, _ in log.messages[topic])


def event_times(log, role: str, kind: str) -> list[int]:
    return [t for t, e in log.messages.get(f"/{role}/events", []) if e["kind"] == kind]


def restart(sides, victim):
    """Both sides coupled, the victim killed with SIGKILL and started again: (the new process's
    first tick, the survivor's 'peer restarted', both sides' 'coupled' after it, the bound,
    the logs), each a log time in ns."""
    survivor = "master" if victim == "slave" else "slave"
    pm = free_port()
    # the survivor runs long enough for any start-up time of the new process (seconds on a
    # loaded machine); the new one's shorter run ends both (its stop flag)
    sets = {"master": [*common_sets("restart-test", 30.0), f"zenoh.listen=[{ep(pm)}]"],
            "slave": [*common_sets("restart-test", 30.0), f"zenoh.connect=[{ep(pm)}]"]}
    for role in ("master", "slave"):
        sides.start(role, *sets[role])
    for role in ("master", "slave"):
        wait_for_event(sides, role, role, lambda e: e["kind"] == "coupled", 30)
    time.sleep(1.0)
    os.killpg(sides.procs[victim].pid, signal.SIGKILL)
    sides.procs[victim].wait(10)
    wait_for_event(sides, survivor, survivor, lambda e: e["kind"] == "safe", 10)
    time.sleep(0.5)
    again = victim + "-again"
    sides.start(victim, *sets[victim], "runtime.duration_s=3.0", name=again)
    assert sides.wait(again, 60) == 0, sides.stderr(again)
    assert sides.wait(survivor, 60) == 0, sides.stderr(survivor)

    new = read_log(sides.log(again))
    old = read_log(sides.log(survivor))
    t0 = first_log_time(new, f"/{victim}/tick")
    bound_ns = int((TIMEOUT_MS * 1e-3 + RAMP_S + MARGIN_S) * 1e9)
    restarted = event_times(old, survivor, "peer restarted")
    assert len(restarted) == 1 and restarted[0] >= t0
    coupled_new = event_times(new, victim, "coupled")
    coupled_old = [t for t in event_times(old, survivor, "coupled") if t > restarted[0]]
    assert coupled_new and coupled_old, (events(new, victim), events(old, survivor))
    # the figures of docs/wire.md (pytest -s prints them)
    print(json.dumps({"victim": victim, "ms_after_first_tick": {
        "restarted_coupled": (coupled_new[0] - t0) / 1e6,
        "survivor_coupled": (coupled_old[0] - t0) / 1e6,
        "survivor_peer_restarted": (restarted[0] - t0) / 1e6}}))
    return t0, restarted, coupled_new, coupled_old, bound_ns, new, old


@pytest.mark.parametrize("victim", ["slave", "master"])
def test_kill_9_and_restart_couples_again(sides, victim):
    survivor = "master" if victim == "slave" else "slave"
    t0, restarted, coupled_new, coupled_old, _, new, old = restart(sides, victim)
    s_old = summary(sides, survivor)
    assert s_old["link"]["peer_restarts"] == 1
    # the survivor went back through safe mode and a fresh ramp, as at start
    kinds = [e["kind"] for e in events(old, survivor)]
    i = kinds.index("peer restarted")
    assert "ramp" in kinds[i:] and "coupled" in kinds[i:]


@pytest.mark.realtime
@pytest.mark.parametrize("victim", ["slave", "master"])
def test_kill_9_and_restart_couples_again_within_timeout_plus_ramp(sides, victim):
    t0, _, coupled_new, coupled_old, bound_ns, _, _ = restart(sides, victim)
    assert coupled_new[0] - t0 <= bound_ns, (coupled_new[0] - t0) * 1e-9
    assert coupled_old[0] - t0 <= bound_ns, (coupled_old[0] - t0) * 1e-9
    # neither side counts as coupled alone for longer than one ramp
    assert abs(coupled_new[0] - coupled_old[0]) <= int(RAMP_S * 1e9)


def run_side(tmp_path: Path, role: str, *sets: str, env: dict | None = None, timeout: float = 60
             ) -> tuple[subprocess.CompletedProcess, list[dict]]:
    from conftest import teleop_cmd
    log = tmp_path / f"{role}-{len(list(tmp_path.glob('*.mcap')))}.mcap"
    r = subprocess.run([*teleop_cmd(), role, *sum((["--set", s] for s in sets), []),
                        "--log", str(log)], capture_output=True, text=True, timeout=timeout,
                       env=env if env is not None else os.environ)
    evs = events(read_log(log), role) if log.exists() else []
    return r, evs


def one_line_error(r: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("teleop: error:")]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def never_enabled(evs: list[dict]) -> bool:
    return not any(e["kind"] in ("start", "disabled") for e in evs)


def no_key_env() -> dict:
    return {k: v for k, v in os.environ.items() if k != KEY_ENV}


def test_no_key_beyond_loopback_refuses_to_start(tmp_path):
    for exposed in ([f'zenoh.listen=["tcp/0.0.0.0:{free_port()}"]'], ['zenoh.scouting="on"']):
        r, evs = run_side(tmp_path, "master", *exposed, env=no_key_env())
        line = one_line_error(r)
        assert "link.key_file" in line and "loopback" in line
        assert never_enabled(evs)


def test_allow_unauthenticated_starts_with_a_warning(tmp_path):
    r, evs = run_side(tmp_path, "master", f'zenoh.listen=["tcp/0.0.0.0:{free_port()}"]',
                      "link.allow_unauthenticated=true", "runtime.wait_for_peer_s=0.5",
                      env=no_key_env())
    assert "not heard" in one_line_error(r)
    warn = [e for e in evs if e["kind"] == "warning" and "unauthenticated" in e["detail"]]
    assert warn and "warning: link unauthenticated" in r.stderr


def test_a_key_file_open_to_others_or_not_a_key_is_refused(tmp_path):
    key = tmp_path / "link.key"
    write_key(str(key))
    key.chmod(0o644)
    r, evs = run_side(tmp_path, "master", f'link.key_file="{key}"')
    line = one_line_error(r)
    assert "link.key_file" in line and "chmod 600" in line and never_enabled(evs)
    key.write_text("not hex\n")
    key.chmod(0o600)
    line = one_line_error(run_side(tmp_path, "master", f'link.key_file="{key}"')[0])
    assert "does not hold a link key" in line and "keygen" in line
    env = dict(os.environ, **{KEY_ENV: "abc"})
    assert KEY_ENV in one_line_error(run_side(tmp_path, "master", env=env)[0])


def test_keygen_writes_an_owner_only_key_and_never_overwrites(tmp_path):
    from conftest import teleop_cmd
    out = tmp_path / "k"
    r = subprocess.run([*teleop_cmd(), "keygen", "--out", str(out)], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert out.stat().st_mode & 0o777 == 0o600
    key = parse_key(out.read_text())
    assert key is not None and len(key) == 32
    r = subprocess.run([*teleop_cmd(), "keygen", "--out", str(out)], capture_output=True,
                       text=True, timeout=30)
    assert "exists" in one_line_error(r) and parse_key(out.read_text()) == key


def test_another_key_on_the_other_side_is_named_within_seconds(tmp_path):
    from conftest import teleop_cmd
    port = free_port()
    sets = ["link.session=wrong-key", "runtime.wait_for_peer_s=30", "runtime.rt_priority=0"]
    procs = {}
    for role, where, key in (("master", "listen", new_key_text()), ("slave", "connect", new_key_text())):
        env = dict(os.environ, **{KEY_ENV: key.strip()})
        procs[role] = subprocess.Popen(
            [*teleop_cmd(), role, *sum((["--set", s] for s in [*sets, f"zenoh.{where}=[{ep(port)}]"]), []),
             "--log", str(tmp_path / f"{role}.mcap")], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True)
    try:
        for role, p in procs.items():
            _, err = p.communicate(timeout=25)      # well before runtime.wait_for_peer_s
            r = subprocess.CompletedProcess(p.args, p.returncode, "", err)
            line = one_line_error(r)
            assert "failed authentication" in line and "different link keys" in line, line
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()


def test_a_period_at_or_beyond_the_link_timeout_is_rejected_at_start(tmp_path):
    r, evs = run_side(tmp_path, "master", "runtime.period_s=0.06")
    line = one_line_error(r)
    assert "runtime.period_s" in line and "link.timeout_ms" in line and not evs


def test_the_console_line_tells_safe_spells_and_rejections():
    from common.runtime.cli import link_line, safe_spells
    nan = float("nan")
    evs = [{"t_s": nan, "kind": "start", "detail": ""},
           {"t_s": 0.0, "kind": "ramp", "detail": "peer heard: coupling ramps in"},
           {"t_s": 0.2, "kind": "coupled", "detail": "coupled"},
           {"t_s": 1.0, "kind": "safe", "detail": "link lost: safe mode"},
           {"t_s": 1.5, "kind": "peer restarted", "detail": "epoch 0x1"},     # same spell
           {"t_s": 1.6, "kind": "ramp", "detail": "link back: coupling ramps in"},
           {"t_s": 1.8, "kind": "coupled", "detail": "coupled"},
           {"t_s": 3.0, "kind": "peer restarted", "detail": "epoch 0x2"},
           {"t_s": 3.25, "kind": "ramp", "detail": "link back: coupling ramps in"},
           {"t_s": 7.0, "kind": "safe", "detail": "link lost: safe mode"}]
    spells = safe_spells(evs, 8.0)
    assert [(round(a, 3), round(d, 3), c) for a, d, c in spells] == [
        (1.0, 0.6, "link lost"), (3.0, 0.25, "peer restarted"), (7.0, 1.0, "link lost")]
    line = link_line({"events": evs, "experiment_s": 8.0,
                      "link": {"rejections": {"mac": 12, "size": 0, "epoch": 3},
                               "peer_restarts": 2, "authenticated": True}})
    assert line.startswith("safe mode 3 times, 1.850 s (link lost 2, peer restarted 1)")
    assert "rejected mac 12, epoch 3" in line and "size" not in line
    assert "peer restarted 2 times" in line


@pytest.mark.skipif(__import__("shutil").which("openssl") is None, reason="needs openssl")
@pytest.mark.parametrize("mtls", [False, True], ids=["wrong-ca", "certificate-refused"])
def test_a_refused_tls_handshake_is_named_within_seconds(tmp_path, mtls):
    from conftest import teleop_cmd
    from test_link_zenoh import make_certs, tls_sets
    good, other = make_certs(tmp_path / "good", "good"), make_certs(tmp_path / "other", "other")
    port = free_port()
    base = ["link.session=tls-refused", "runtime.wait_for_peer_s=60", "runtime.rt_priority=0"]
    m_sets = [*base, f'zenoh.listen=["tls/127.0.0.1:{port}"]',
              *tls_sets(good, listen=True, mtls=mtls)]
    # wrong-ca: the slave trusts only the other CA; certificate-refused: it trusts the right CA
    # but presents a certificate of the other one, which the mutual-TLS master refuses
    s_sets = [*base, f'zenoh.connect=["tls/localhost:{port}"]',
              *(tls_sets(other, mtls=True, ca=good["ca"]) if mtls else tls_sets(other))]
    master = subprocess.Popen([*teleop_cmd(), "master", *sum((["--set", s] for s in m_sets), []),
                               "--log", str(tmp_path / "master.mcap")], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        r, evs = run_side(tmp_path, "slave", *s_sets, timeout=40)   # well before the 60 s wait
        line = one_line_error(r)
        assert "TLS" in line and "refused" in line, line
        assert ("zenoh.tls_cert" in line) if mtls else ("zenoh.tls_root_ca" in line), line
        assert not any(e["kind"] in ("ramp", "coupled") for e in evs)
    finally:
        master.terminate()
        try:
            master.wait(15)
        except subprocess.TimeoutExpired:
            master.kill()
            master.wait(5)


def stop_drives(p: subprocess.Popen) -> dict[str, int]:
    """SIGTERM the simulated drives; how many frames each drive received, from its last line."""
    os.killpg(p.pid, signal.SIGTERM)
    out, _ = p.communicate(timeout=20)
    got = {}
    for line in out.splitlines():
        words = line.split()
        if len(words) >= 3 and words[1] == "done" and words[2].startswith("received="):
            got[words[0]] = int(words[2].split("=", 1)[1])
    return got


@pytest.mark.parametrize("case", ["other-key", "wrong-ca"])
def test_a_side_that_cannot_authenticate_its_peer_sends_nothing_to_its_motor(sides, tmp_path,
                                                                            case):
    """Both sides drive simulated CAN drives (sim.drives.pair, udp_multicast). With another key on
    each side both exit 2 naming the key; with a slave that trusts another CA it exits 2 naming
    the refused TLS handshake and the master waits until it is stopped. Neither drive receives
    a single frame: no enable, no command, not even a disable."""
    from sim.drives.pair import ROLE_CONFIGS, bus_sets, start_drives, stop_process, unique_bus
    protocol = "mit" if case == "other-key" else "odrive"
    group, port = unique_bus()
    procs: list[subprocess.Popen] = []
    drives = start_drives(protocol, group, port, [], {}, 60.0, procs, tmp_path / "drives.txt")
    try:
        zport = free_port()
        base = [f"link.session=refused-{case}", "runtime.wait_for_peer_s=60",
                "runtime.rt_priority=0", "zenoh.rt_priority=0", "zenoh.connect_retry_ms=20"]
        if case == "other-key":
            keys = {"master": new_key_text().strip(), "slave": new_key_text().strip()}
            where = {"master": [f"zenoh.listen=[{ep(zport)}]", "zenoh.connect=[]"],
                     "slave": ["zenoh.listen=[]", f"zenoh.connect=[{ep(zport)}]"]}
        else:
            from test_link_zenoh import make_certs, tls_sets
            good, other = make_certs(tmp_path / "good", "good"), make_certs(tmp_path / "other", "other")
            keys = dict.fromkeys(("master", "slave"), new_key_text().strip())
            where = {"master": [f'zenoh.listen=["tls/127.0.0.1:{zport}"]', "zenoh.connect=[]",
                                *tls_sets(good, listen=True, mtls=True)],
                     "slave": ["zenoh.listen=[]", f'zenoh.connect=["tls/localhost:{zport}"]',
                               *tls_sets(other)]}
        for role in ("master", "slave"):
            os.environ[KEY_ENV], old = keys[role], os.environ.get(KEY_ENV)
            try:
                sides.start(role, *base, *bus_sets(role, group, port, protocol), *where[role],
                            config=ROLE_CONFIGS[role])
            finally:
                if old is None:
                    os.environ.pop(KEY_ENV)
                else:
                    os.environ[KEY_ENV] = old
        refused = ("master", "slave") if case == "other-key" else ("slave",)
        for role in refused:
            sides.wait(role, 40)                # well before runtime.wait_for_peer_s
            line = one_line_error(subprocess.CompletedProcess([], sides.procs[role].returncode,
                                                              "", sides.stderr(role)))
            if case == "other-key":
                assert "failed authentication" in line and "link.key_file" in line, line
                assert KEY_ENV in line, line
            else:
                assert "TLS" in line and "refused" in line and "zenoh.tls_root_ca" in line, line
        if case == "wrong-ca":
            os.killpg(sides.procs["master"].pid, signal.SIGTERM)
            assert sides.wait("master", 20) == 0, sides.stderr("master")
            stop = [e for e in events(read_log(sides.log("master")), "master")
                    if e["kind"] == "stop"]
            assert stop and "actuator was not opened" in stop[0]["detail"], stop
        for role in ("master", "slave"):
            assert never_enabled(events(read_log(sides.log(role)), role))
        assert stop_drives(drives) == {"master": 0, "slave": 0}
    finally:
        for p in procs:
            stop_process(p)
