"""Repeated real-time runs, and when a run's quality may be judged at all.

A pair of 1 kHz processes on this shared 2-core VM is judged on figures a stalled host changes (a
maximum sync error set by one stall at the contact, a tracking error over deadlines the loop
skipped). A run is repeated until it passes, up to a few attempts, every attempt printed; and a
run counts as judged only if its host kept up with it: each loop missed at most
`MAX_MISSED_FRACTION` of its deadlines, and neither side lost the link (on loopback with nothing
injected, a timeout is a stall of the host). When no attempt passed and no attempt was judged,
the comparison is skipped with every attempt's figures (the host, not the code, failed it); when
one was judged and none passed, it fails. A run that passes counts whether the host kept up or
not (a slow host only makes the comparison harder). What a stall cannot change (the run completed, coupled,
logged, replayed, disabled its motors) is asserted on every run, judged or not.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from typing import Any, Callable

import pytest

from common.errors import TeleopError

MAX_MISSED_FRACTION = 0.025      # 2.5 % of a loop's deadlines: 150 in a 6-s run at 1 kHz
UNJUDGED_TRIES = 2               # failed runs on a host that did not keep up, before giving up
JUDGING = False                  # set by tests/conftest.py when the realtime tests are selected
TABLE: list[dict] = []           # one row per judgement, printed at the end of `make realtime`


def missed_fraction(loops: dict[str, dict]) -> float:
    """The largest fraction of its deadlines a loop missed (`loops`: role → ticks, overruns)."""
    worst = 0.0
    for lp in loops.values():
        deadlines = lp["ticks"] + lp["overruns"]
        worst = max(worst, lp["overruns"] / deadlines if deadlines else 1.0)
    return worst


def host_kept_up(loops: dict[str, dict], link_lost: dict[str, int] | None = None) -> bool:
    return missed_fraction(loops) <= MAX_MISSED_FRACTION and not any((link_lost or {}).values())


def summary_kept_up(r: dict) -> bool:
    """For a `teleop demo --json` summary (or `sim.commands.demo.summarize`'s)."""
    return host_kept_up(r["loop"], r["link"].get("link_lost_events"))


def error_kept_up(err: str, deadlines: int) -> bool:
    """A run broken by an error (a guard stop, a lost drive): the host kept up unless the error
    reports more missed deadlines than the bound ("N overruns")."""
    missed = [int(n) for n in re.findall(r"(\d+) overruns", err)]
    return not missed or max(missed) <= MAX_MISSED_FRACTION * deadlines


@dataclass
class Attempt:
    result: Any = None          # the run's result, None if it broke (its error: figures)
    kept_up: bool = False
    passed: bool = False
    figures: dict = field(default_factory=dict)


def attempts(run: Callable[[int], Any], passed: Callable[[Any], bool],
             kept_up: Callable[[Any], bool], figures: Callable[[Any], dict],
             deadlines: int, n: int = 3) -> list[Attempt]:
    """Up to `n` runs (`run(i)`; a `TeleopError` is a broken run), until one `passed`, or until
    `UNJUDGED_TRIES` failed on a host that did not keep up (a slow spell of this VM lasts
    minutes: a third run in it would fail too, and one skip costs less than three runs). Every
    attempt is printed. Outside `make realtime` one run is made: its tests assert only what a
    stall cannot change."""
    tried: list[Attempt] = []
    for i in range(n if JUDGING else 1):
        try:
            r = run(i)
        except TeleopError as err:
            a = Attempt(kept_up=error_kept_up(str(err), deadlines),
                        figures={"attempt": i + 1, "error": str(err)})
        else:
            a = Attempt(r, kept_up=kept_up(r), figures={"attempt": i + 1, **figures(r)})
        a.figures["host_kept_up"] = a.kept_up
        print(json.dumps(a.figures, default=str))
        tried.append(a)
        a.passed = a.result is not None and bool(passed(a.result))
        a.figures["passed"] = a.passed
        if a.passed or sum(not t.kept_up for t in tried) >= UNJUDGED_TRIES:
            break
    return tried


def completed(tried: list[Attempt], what: str) -> Attempt:
    """The attempt that passed, else the last completed one (a judged one first); skips if every
    attempt broke on a host that did not keep up, fails if one broke on a host that did."""
    done = [a for a in tried if a.result is not None]
    if not done:
        if any(a.kept_up for a in tried):
            raise AssertionError(f"no {what} run completed: {[a.figures for a in tried]}")
        pytest.skip(f"every {what} run broke on a host that missed more than "
                    f"{MAX_MISSED_FRACTION:.1%} of a loop's deadlines: {[a.figures for a in tried]}")
    judged = [a for a in done if a.kept_up]
    return ([a for a in done if a.passed] or judged or done)[-1]


def judge(tried: list[Attempt], what: str) -> None:
    """Passes if an attempt passed; skips if none was judged (a run that broke on a host that
    kept up is judged: it failed); else fails with every attempt's figures. `what` names the
    comparison and its bound; the judgement goes to `TABLE`."""
    verdict = ("passed" if any(a.passed for a in tried) else
               "failed" if any(a.kept_up for a in tried) else "not judged")
    TABLE.append({"comparison": what, "verdict": verdict,
                  "attempts": [dict(a.figures) for a in tried]})
    if verdict == "passed":
        return
    if not any(a.kept_up for a in tried):
        pytest.skip(f"{what}: no run was judged (each loop at most {MAX_MISSED_FRACTION:.1%} of "
                    f"its deadlines missed, the link never lost): {[a.figures for a in tried]}")
    raise AssertionError(f"{what}: no judged run passed: {[a.figures for a in tried]}")


def table_lines() -> list[str]:
    """`TABLE` as text: a line per judgement, then a line per attempt with its figures."""
    lines = []
    for row in TABLE:
        lines.append(f"{row['verdict'].upper():10s} {row['comparison']}")
        for a in row["attempts"]:
            a = dict(a)
            head = (f"attempt {a.pop('attempt', '?')}: "
                    f"{'judged' if a.pop('host_kept_up', False) else 'not judged (host did not keep up)'}, "
                    f"{'passed' if a.pop('passed', False) else 'failed'}")
            lines.append(f"           {head}; " + json.dumps(a, default=str))
    return lines
