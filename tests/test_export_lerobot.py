"""`teleop export lerobot` on real demo sessions: the dataset's files read back with pyarrow in
LeRobot's v3.0 layout, its features as info.json says, its statistics those of its data, one
episode per session, SI units; a degraded session refused unless allowed; bad inputs refused
with one line and exit 2 (and `teleop log info` says two runs' logs are not one session)."""

from __future__ import annotations

import json
import math
import subprocess

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from mcap.writer import Writer

from conftest import teleop_cmd
from demo_support import demo
from common.log.mcaplog import read_log

pytestmark = pytest.mark.system

FPS = 50
DURATION_S = 2
# the operator pushes the master 5 deg from 0.2 s: the plants move and meet the wall
MOVING = ("operator.kind=script", "operator.script=[[0.2, 0.0], [0.8, 5.0], [2.0, 5.0]]")
# half the master→slave packets lost in bursts of 200 on average (seeded; ~5 bursts in 2 s, each
# longer than the 50-ms link timeout with odds 0.78): the slave goes to safe mode, whatever the
# host's load
LOSSY = ("link.m2s.loss=0.5", "link.m2s.loss_model=gilbert_elliott", "link.m2s.burst_length=200")
FEATURES = ("observation.state", "observation.effort", "action", "timestamp", "frame_index",
            "episode_index", "index", "task_index")


def export(*args, out=None):
    cmd = [*teleop_cmd(), "export", "lerobot", *map(str, args)]
    if out is not None:
        cmd += ["--out", str(out)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


def refused(r, *words):
    """One line on stderr, exit 2, no traceback, naming what is wrong."""
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two sessions in which the plants move, the second with bursts of lost packets."""
    root = tmp_path_factory.mktemp("export")
    out = {}
    for name, sets in (("a", MOVING), ("b", MOVING + LOSSY)):
        demo(root / name, *sets, duration=DURATION_S)
        out[name] = [root / name / "master.mcap", root / name / "slave.mcap"]
    return out


def degraded(paths) -> bool:
    """A safe-mode tick or more than 1 % missed deadlines in either side's experiment window,
    from the logs themselves."""
    for p in paths:
        d = read_log(p)
        role = "master" if "/master/tick" in d.messages else "slave"
        a = d.arrays(f"/{role}/tick")
        w = (a["t_s"] >= 0) & (a["t_s"] < DURATION_S - 1e-9)
        missed = a["missed"][w].sum()
        if (a["phase"][w] == 3).any() or missed > 0.01 * (w.sum() + missed):
            return True
    return False


def overlap_s(paths) -> float:
    """How long both sides ran the experiment, from their ticks' monotonic deadlines (one
    host: one clock)."""
    spans = []
    for p in paths:
        d = read_log(p)
        role = "master" if "/master/tick" in d.messages else "slave"
        a = d.arrays(f"/{role}/tick")
        w = (a["t_s"] >= 0) & (a["t_s"] < DURATION_S - 1e-9)
        spans.append((a["deadline_ns"][w][0], a["deadline_ns"][w][-1]))
    return (min(e for _, e in spans) - max(s for s, _ in spans)) * 1e-9


def arrow_type(ft: dict) -> pa.DataType:
    """The column type `datasets` gives a LeRobot feature: a shape-(1,) one plain values, a
    vector a fixed-size list."""
    t = {"float32": pa.float32(), "int64": pa.int64()}[ft["dtype"]]
    return t if ft["shape"] == [1] else pa.list_(t, ft["shape"][0])


def test_two_sessions_make_two_episodes_that_read_back_as_info_json_says(runs, tmp_path):
    out = tmp_path / "ds"
    # reversed and mixed: sessions are found by their link epochs, not by the order given
    r = export(runs["b"][1], runs["a"][0], runs["b"][0], runs["a"][1], "--fps", FPS,
               "--task", "push the wall", "--allow-degraded", out=out)
    assert r.returncode == 0, r.stderr
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == FPS
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["chunks_size"] == 1000 and info["total_episodes"] == 2 and info["total_tasks"] == 1
    assert set(info["features"]) == set(FEATURES)
    state = info["features"]["observation.state"]
    assert state["names"] == ["joint.pos", "joint.vel"] and state["info"]["units"] == ["rad", "rad/s"]
    assert state["info"]["low_pass"]["cutoff_hz"] <= 0.4 * FPS
    assert info["features"]["observation.effort"]["info"]["nm_per_force_unit"] == [0.1]

    data = pq.read_table(out / "data/chunk-000/file-000.parquet")
    assert data.num_rows == info["total_frames"]
    for k, ft in info["features"].items():
        assert data.schema.field(k).type == arrow_type(ft), k
    cols = {k: np.array(data.column(k).to_pylist()) for k in FEATURES}

    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in eps] == [0, 1]
    assert [e["tasks"] for e in eps] == [["push the wall"]] * 2
    tasks = pq.read_table(out / "meta/tasks.parquet").to_pylist()
    assert tasks == [{"task_index": 0, "task": "push the wall"}]
    # in the order they ran, each the frames of its own two logs
    first = [e["teleop/master_log"] for e in eps]
    assert first == [str(runs["a"][0]), str(runs["b"][0])]
    index = 0
    for e, name in zip(eps, ("a", "b")):
        n = e["length"]
        assert abs(n - overlap_s(runs[name]) * FPS) <= 1, (n, overlap_s(runs[name]))
        assert e["dataset_from_index"] == index and e["dataset_to_index"] == index + n
        rows = slice(index, index + n)
        assert (cols["episode_index"][rows] == e["episode_index"]).all()
        assert list(cols["frame_index"][rows]) == list(range(n))
        assert list(cols["index"][rows]) == list(range(index, index + n))
        np.testing.assert_allclose(cols["timestamp"][rows], np.arange(n) / FPS, rtol=0, atol=1e-6)
        assert e["teleop/degraded"] == degraded(runs[name])
        # per-episode statistics, as LeRobot keeps them (stats/<feature>/<stat>)
        np.testing.assert_allclose(e["stats/action/max"], cols["action"][rows].max(axis=0),
                                   rtol=1e-6)
        assert e["stats/action/count"] == [n]
        index += n

    stats = json.loads((out / "meta/stats.json").read_text())
    assert set(stats) == set(FEATURES)
    for k in FEATURES:
        v = cols[k].reshape(len(cols[k]), -1).astype(np.float64)
        s = stats[k]
        # the same float32 values summed in another order: equal within a few ulps of float64
        for stat, ref in (("min", v.min(0)), ("max", v.max(0)), ("mean", v.mean(0)),
                          ("std", v.std(0))):
            np.testing.assert_allclose(s[stat], ref, rtol=1e-9, atol=1e-12, err_msg=f"{k} {stat}")
        for q in (0.01, 0.10, 0.50, 0.90, 0.99):
            np.testing.assert_allclose(s[f"q{int(q * 100):02d}"], np.quantile(v, q, axis=0),
                                       rtol=1e-9, atol=1e-12)
        assert s["count"] == [len(v)]


def test_the_values_are_the_logs_in_si_units(runs, tmp_path):
    out = tmp_path / "ds"
    assert export(*runs["a"], "--allow-degraded", out=out).returncode == 0
    data = pq.read_table(out / "data/chunk-000/file-000.parquet")
    state = np.array(data.column("observation.state").to_pylist())
    effort = np.array(data.column("observation.effort").to_pylist())
    action = np.array(data.column("action").to_pylist())
    ticks = {r: read_log(p).arrays(f"/{r}/tick") for r, p in zip(("master", "slave"), runs["a"])}
    # the logs in degrees and force units, the dataset in rad and N·m through the default
    # can.* conversion (57.3 deg a rad, 0.1 N·m a force unit). The frames are low-passed at
    # 20 Hz and sampled at 50 Hz: their mean is the ticks' within the filter's lag (~11 ms)
    # times the signal's slope, a few % of its range; a wrong unit is a factor of 10 or 57
    for got, role, key, scale in ((state[:, 0], "slave", "x1", math.pi / 180),
                                  (action[:, 0], "master", "x1", math.pi / 180),
                                  (effort, "slave", "u_f", 0.1),
                                  (action[:, 2], "master", "u_f", 0.1)):
        a = ticks[role]
        w = (a["t_s"] >= 0) & (a["t_s"] < DURATION_S - 1e-9)
        want = a[key][w] * scale
        span = np.abs(want).max()
        assert span > 0, (role, key)
        assert abs(got.mean() - want.mean()) <= 0.1 * span, (role, key, got.mean(), want.mean())
        assert np.abs(got).max() <= 1.1 * span, (role, key)
    assert np.abs(action[:, 0]).max() > math.radians(1.0)        # the master moved


def test_a_degraded_session_is_refused_unless_allowed_and_then_flagged(runs, tmp_path):
    assert degraded(runs["b"])
    line = refused(export(*runs["b"], out=tmp_path / "no"), "safe mode", "--allow-degraded")
    assert str(runs["b"][0]) in line and not (tmp_path / "no").exists()
    r = export(*runs["b"], "--allow-degraded", out=tmp_path / "yes")
    assert r.returncode == 0, r.stderr
    ep = pq.read_table(tmp_path / "yes/meta/episodes/chunk-000/file-000.parquet").to_pylist()[0]
    assert ep["teleop/degraded"] is True and "safe mode" in ep["teleop/degraded_reason"]


def test_bad_inputs_are_refused_with_one_line(runs, tmp_path):
    out = tmp_path / "ds"
    refused(export(runs["a"][0], out=out), str(runs["a"][0]), "no slave log")
    # the master of one run and the slave of another: neither names the other's epoch
    refused(export(runs["a"][0], runs["b"][1], out=out), "no slave log", "of its session")
    r = subprocess.run([*teleop_cmd(), "log", "info", "--json", str(runs["a"][0]),
                        str(runs["b"][1])], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "not one session" in json.loads(r.stdout)[0]["clock_offset"]["error"]
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/camera", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    refused(export(foreign, *runs["a"], out=out), "foreign.mcap", "not a teleop side's log")
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("hello")
    refused(export(not_mcap, *runs["a"], out=out), "notes.mcap")
    refused(export(*runs["a"], "--fps", 2000, out=out), "--fps 2000", "tick rate")
    assert not out.exists()
    out.mkdir()
    (out / "x").write_text("")
    refused(export(*runs["a"], "--allow-degraded", out=out), "not an empty directory")


def test_an_arms_session_has_a_value_per_joint_in_each_feature(tmp_path):
    # 2 s: a stall of a loaded host at a side's start must not leave the sides no common time
    duration = 2.0
    r = subprocess.run([*teleop_cmd(), "demo", "--joints", "2", "--duration", str(duration),
                        "--out", str(tmp_path / "arm"), *sum((["--set", x] for x in MOVING), [])],
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr[-2000:]
    out = tmp_path / "ds"
    r = export(tmp_path / "arm/master.mcap", tmp_path / "arm/slave.mcap", "--allow-degraded",
               out=out)
    assert r.returncode == 0, r.stderr
    info = json.loads((out / "meta/info.json").read_text())
    feats = info["features"]
    assert feats["observation.state"]["names"] == ["joint0.pos", "joint1.pos", "joint0.vel",
                                                   "joint1.vel"]
    assert [feats[k]["shape"] for k in ("observation.state", "observation.effort", "action")] \
        == [[4], [2], [6]]
    data = pq.read_table(out / "data/chunk-000/file-000.parquet")
    for k, ft in feats.items():
        assert data.schema.field(k).type == arrow_type(ft), k
    # each joint's column is the slave's logged positions of that joint, in rad: their means
    # within the filter's lag, as in the single joint's test
    state = np.array(data.column("observation.state").to_pylist())
    a = read_log(tmp_path / "arm/slave.mcap").arrays("/slave/tick")
    x1 = np.radians(a["x1"][(a["t_s"] >= 0) & (a["t_s"] < duration - 1e-9)])
    spans = np.abs(x1).max(axis=0)
    assert (spans > np.radians(1.0)).all()
    for j in range(2):
        assert abs(state[:, j].mean() - x1[:, j].mean()) <= 0.1 * spans[j], j


def test_lerobot_loads_the_dataset_where_it_is_installed(runs, tmp_path):
    lerobot = pytest.importorskip("lerobot.datasets.lerobot_dataset")
    out = tmp_path / "ds"
    assert export(*runs["a"], *runs["b"], "--allow-degraded", out=out).returncode == 0
    ds = lerobot.LeRobotDataset("local/teleop", root=out)
    assert ds.num_episodes == 2 and len(ds) == json.loads(
        (out / "meta/info.json").read_text())["total_frames"]
    item = ds[3]
    assert tuple(item["observation.state"].shape) == (2,) and tuple(item["action"].shape) == (3,)
