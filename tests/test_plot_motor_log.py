"""`teleop plot` of motor logs: the drive knows no true state (x_true = NaN), so the measured
position and velocity are drawn instead of empty panels."""

from __future__ import annotations

import math

import numpy as np

from common.cli.main import main
from common.log.mcaplog import McapSink, read_log
from common.runtime.records import TICK_FIELDS
from common.errors import LogError
from sim.logs.metrics import measured_if_no_truth, pair_traces
import pytest

pytestmark = pytest.mark.pure


def write_ticks(path, role: str, n: int = 200, truth: bool = False, phase: float = 0.0,
                t0: float = 0.0) -> None:
    sink = McapSink(str(path), threaded=False)
    ch = sink.channel(f"/{role}/tick", "teleop.Tick", TICK_FIELDS)
    for i in range(n):
        t = t0 + i * 1e-3
        x = math.sin(10 * t + phase)
        rec = {k: 0.0 for k, v in TICK_FIELDS.items() if v == "number"}
        rec.update({k: 0 for k, v in TICK_FIELDS.items() if v == "integer"})
        rec.update(t_s=t, seq=i, x1=x, x2=10 * math.cos(10 * t + phase),
                   x_true=x if truth else math.nan, v_true=math.nan,
                   f_ext_true=math.nan)
        sink.put(ch, 1_000_000_000 + i * 1_000_000, rec)
    sink.close()


def test_measured_states_stand_in_for_absent_true_ones(tmp_path):
    write_ticks(tmp_path / "m.mcap", "master")
    write_ticks(tmp_path / "s.mcap", "slave", phase=0.3)
    m, s = read_log(tmp_path / "m.mcap"), read_log(tmp_path / "s.mcap")
    used: list[str] = []
    tr = pair_traces(m, s, align="experiment", measured=used)
    assert used == ["master", "slave"]
    assert np.all(np.isfinite(tr["x_m"])) and np.all(np.isfinite(tr["x_s"]))
    np.testing.assert_allclose(tr["x_m"], m.arrays("/master/tick")["x1"][: len(tr["x_m"])])
    # a log with true states keeps them
    write_ticks(tmp_path / "t.mcap", "master", truth=True, phase=1.0)
    a, replaced = measured_if_no_truth(read_log(tmp_path / "t.mcap").arrays("/master/tick"))
    assert not replaced and np.all(np.isfinite(a["x_true"]))


def test_plot_of_a_motor_log_draws_its_measured_position(tmp_path, capsys):
    write_ticks(tmp_path / "m.mcap", "master")
    out = tmp_path / "p.png"
    assert main(["plot", str(tmp_path / "m.mcap"), "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out


def test_logs_whose_experiments_do_not_overlap_are_one_line(tmp_path):
    # a stall at a short run's start can leave the sides' experiment windows apart: the metrics
    # then have no samples, which must read as what happened, not as an IndexError
    write_ticks(tmp_path / "m.mcap", "master", truth=True)
    write_ticks(tmp_path / "s.mcap", "slave", truth=True, t0=1.0)
    m, s = read_log(tmp_path / "m.mcap"), read_log(tmp_path / "s.mcap")
    with pytest.raises(LogError, match="share no experiment time") as err:
        pair_traces(m, s, align="experiment")
    assert "\n" not in str(err.value) and "--duration" in str(err.value)
