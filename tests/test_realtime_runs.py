"""The rule that decides when a real-time run is judged (`tests/realtime_runs.py`), on made-up
runs: a pass counts on any host, a judged failure fails, only unjudged failures skip."""

import pytest

import realtime_runs as rr
from common.errors import TeleopError

pytestmark = pytest.mark.pure

DEADLINES = 1000
SLOW = int(0.5 * DEADLINES)                      # far past the bound
FINE = int(0.5 * rr.MAX_MISSED_FRACTION * DEADLINES)


@pytest.fixture(autouse=True)
def judging(monkeypatch):
    """As under `make realtime`, with a table of its own."""
    monkeypatch.setattr(rr, "JUDGING", True)
    monkeypatch.setattr(rr, "TABLE", [])


def runs(*outcomes):
    """run(i) giving each outcome in turn: a dict is a completed run, a str the error of a
    broken one."""
    it = iter(outcomes)

    def run(i):
        got = next(it)
        if isinstance(got, str):
            raise TeleopError(got)
        return got
    return run


def tried(*outcomes):
    return rr.attempts(runs(*outcomes), lambda r: r["ok"],
                       lambda r: rr.host_kept_up({"side": {"ticks": DEADLINES - r["over"],
                                                           "overruns": r["over"]}}),
                       lambda r: dict(r), DEADLINES)


def test_a_run_that_passes_counts_even_on_a_host_that_did_not_keep_up():
    t = tried({"over": SLOW, "ok": True}, {"over": FINE, "ok": False})
    assert len(t) == 1 and t[0].passed and not t[0].kept_up
    rr.judge(t, "made-up")
    assert rr.completed(t, "made-up") is t[0]


def test_failures_on_a_slow_host_stop_after_two_and_skip():
    t = tried(*[{"over": SLOW, "ok": False}] * 3)
    assert len(t) == rr.UNJUDGED_TRIES
    with pytest.raises(pytest.skip.Exception):
        rr.judge(t, "made-up")


def test_a_judged_failure_fails_whatever_else_happened():
    with pytest.raises(AssertionError):
        rr.judge(tried(*[{"over": FINE, "ok": False}] * 3), "made-up")
    # a run broken on a host that kept up is a judged failure too
    t = tried(f"guard stop, {FINE} overruns", {"over": SLOW, "ok": False},
              {"over": SLOW, "ok": False})
    assert len(t) == 3 and t[0].kept_up
    with pytest.raises(AssertionError):
        rr.judge(t, "made-up")


def test_runs_that_all_broke_skip_only_if_each_said_it_missed_its_deadlines():
    with pytest.raises(pytest.skip.Exception):
        rr.completed(tried(f"stop, {SLOW} overruns", f"stop, {SLOW + 1} overruns"), "made-up")
    # an error that says nothing of its deadlines is not the host's
    with pytest.raises(AssertionError):
        rr.completed(tried("stop", "stop", "stop"), "made-up")


def test_a_lost_link_means_the_host_did_not_keep_up():
    loops = {"m": {"ticks": DEADLINES, "overruns": 0}}
    assert rr.host_kept_up(loops) and rr.host_kept_up(loops, {"m": 0})
    assert not rr.host_kept_up(loops, {"m": 1})
    assert rr.missed_fraction({"m": {"ticks": 975, "overruns": 25}}) == 0.025


def test_outside_make_realtime_a_run_is_made_once(monkeypatch):
    monkeypatch.setattr(rr, "JUDGING", False)
    t = tried(*[{"over": FINE, "ok": False}] * 3)
    assert len(t) == 1 and not t[0].passed


def test_each_judgement_is_a_row_of_the_table_with_its_attempts():
    t = tried({"over": SLOW, "ok": False}, {"over": FINE, "ok": True})
    rr.judge(t, "made-up within its bound")
    with pytest.raises(pytest.skip.Exception):
        rr.judge(tried(*[{"over": SLOW, "ok": False}] * 2), "made-up on a slow host")
    assert [r["verdict"] for r in rr.TABLE] == ["passed", "not judged"]
    lines = rr.table_lines()
    assert lines[0].startswith("PASSED") and lines[0].endswith("made-up within its bound")
    assert "attempt 1: not judged (host did not keep up), failed" in lines[1]
    assert "attempt 2: judged, passed" in lines[2] and '"over": ' in lines[2]
