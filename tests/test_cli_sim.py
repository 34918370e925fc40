"""The simulator's commands, run as a user runs them."""

import csv
import json
import subprocess

import pytest

from conftest import teleop_cmd

from sim.batch.metrics import METRIC_NAMES

pytestmark = pytest.mark.system


def teleop(*args, timeout=300):
    r = subprocess.run([*teleop_cmd(), *args], capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr
    return r


def test_sim_json_has_the_spec_metric_names_and_out_writes_mcap_and_png(tmp_path):
    r = teleop("sim", "--estimator", "dob", "--set", "sim.duration_s=7", "--json", "--out", str(tmp_path))
    m = json.loads(r.stdout)
    assert set(METRIC_NAMES) <= set(m)
    assert m["stable"] is True and 0 < m["max_sync_error_deg"] < 0.1
    from common.log.mcaplog import read_log
    log = read_log(tmp_path / "sim-dob.mcap")
    assert log.complete
    ticks = log.arrays("/slave/tick")
    assert len(ticks["t_s"]) == 7000
    assert (tmp_path / "sim-dob.png").stat().st_size > 10_000
    assert "config.toml" in log.attachments


def test_compare_json_keyed_by_estimator():
    m = json.loads(teleop("compare", "--json", "--set", "sim.duration_s=7").stdout)
    assert set(m) == {"dob", "asmo", "smado", "asmado"}
    assert all(set(METRIC_NAMES) <= set(v) for v in m.values())


def test_sweep_writes_csv_and_heatmap(tmp_path):
    r = teleop("sweep", "--grid", "link.delay_ms=0,2", "--grid", "env.stiffness=20,2000",
               "--grid", "estimator.kind=dob,asmado", "--set", "sim.duration_s=7", "--out", str(tmp_path))
    rows = list(csv.DictReader(open(tmp_path / "sweep.csv")))
    assert len(rows) == 8
    assert {r["estimator.kind"] for r in rows} == {"dob", "asmado"}
    assert (tmp_path / "sweep.png").stat().st_size > 10_000
    assert "sweep of 8 runs" in r.stderr       # the progress line


@pytest.mark.parametrize("grid, word", [("nosuch.key=1,2", "nosuch.key"), ("env.stiffness", "KEY=V1")])
def test_sweep_bad_grid_is_one_line(grid, word):
    r = subprocess.run([*teleop_cmd(), "sweep", "--grid", grid], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and word in r.stderr and "Traceback" not in r.stderr


def test_bench_sim_json_reports_its_figures():
    r = teleop("bench", "sim", "--json", "--steps", "200", "--batch", "4", "--set", "sim.duration_s=1")
    d = json.loads(r.stdout)
    assert set(d["estimator_step_us"]) == {"dob", "asmo", "smado", "asmado"}
    assert all(v["1"] > 0 and v["6"] > 0 for v in d["estimator_step_us"].values())
    assert set(d["side_step_us"]) >= {"plain", "matched"} and all(v > 0 for v in d["side_step_us"].values())
    assert d["sim_seconds_per_second"]["single"] > 0 and d["sim_seconds_per_second"]["batch_4"] > 0
