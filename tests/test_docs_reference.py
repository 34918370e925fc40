"""docs/ is reference, not a lab notebook: what is, with the command that shows it.

- docs/benchmarks.md stays short and holds, for each `teleop bench` command of the COMMANDS
  table, a section with the command that made its figures and a table of them, so a new bench
  without a table fails here;
- no file in docs/ reads as a diary: numbered passes ("fifth pass"), commit hashes, "at
  revision", "status against" an issue or this project's "issue N", run dates. History is in git.

The checkers take text, so the first tests show on small samples that each one catches what it
is meant to and lets legitimate text through; the last ones run them on the repository.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from common.cli.main import COMMANDS

pytestmark = pytest.mark.pure

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS_MAX_LINES = 150

# --- diary patterns ------------------------------------------------------------------------------

# A URL is a citation, not a diary line: a link to an upstream file pinned at a commit
# (github.com/<o>/<r>/blob/<hash>/...) or a dated page keeps its hash and date, so URLs are
# blanked out before any pattern is looked for.
_URL = re.compile(r"\b(?:https?|ftp)://[^\s)>\]\"'`]+")

# A commit hash as git abbreviates it (7-12 characters) or in full (40): lower-case hex holding
# both a digit and a letter. Not one: hex with 0x or \x (a CAN id, a wire-format byte), a
# colour (#4e79a7), the mantissa of a float (1.234567e-05, 0.0018071), upper-case hex (7FF),
# words without a digit (deadbeef), and hex dumps of other lengths (a 16-byte MAC, 32
# characters; an 8-byte CAN payload, 16): the wire docs' hex falls under these.
_HEX = re.compile(r"(?<![\w.#\\])(?<!0x)([0-9a-f]{7,12}|[0-9a-f]{40})(?![\w])(?![-+]?\d)")

DIARY: dict[str, re.Pattern[str]] = {
    # "second pass", "6th pass": a dated round of work. An algorithm's steps are written "in two
    # passes" or named ("the probe", "the main pass"), which this does not match.
    "a numbered pass": re.compile(
        r"\b(first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|\d+(st|nd|rd|th))"
        r"[ -]pass(es)?\b", re.I),
    "a revision": re.compile(r"\b(at|before|after|head|main)( the)? revision\b|\brevision [0-9a-f]{7}",
                             re.I),
    "a status against an issue": re.compile(r"\bstatus against\b", re.I),
    # this project's issues are "issue 14"; another project's, cited as a source, keep their
    # GitHub form "issue #249" / "PR #316", which this does not match
    "this project's issue": re.compile(r"\bissues? \d+\b", re.I),
    "a run date": re.compile(r"\b20\d\d-[01]\d-[0-3]\d\b"),
    "this session or branch": re.compile(r"\bthis (session|branch)\b|\bthe morning's\b", re.I),
}


def diary_lines(text: str) -> list[tuple[int, str, str]]:
    """(line number, what, the matched text) for each diary pattern found in text."""
    found = []
    for n, line in enumerate(text.splitlines(), 1):
        line = _URL.sub("", line)
        for what, pattern in DIARY.items():
            found += [(n, what, m.group(0)) for m in pattern.finditer(line)]
        for m in _HEX.finditer(line):
            token = m.group(1)
            if re.search(r"\d", token) and re.search(r"[a-f]", token):
                found.append((n, "a commit hash", token))
    return found


def doc_texts(root: Path):
    """(path, text) of README.md and every text file under root/docs (images and other
    binaries skipped)."""
    for p in [root / "README.md", *sorted((root / "docs").rglob("*"))]:
        if p.is_file():
            try:
                yield p, p.read_text(encoding="utf-8")
            except UnicodeDecodeError:
                continue


# --- benchmark tables ----------------------------------------------------------------------------

_HEADING = re.compile(r"^#{1,6}\s")
_TABLE_RULE = re.compile(r"^\s*\|(\s*:?-{3,}:?\s*\|)+\s*$")


def bench_names() -> list[str]:
    return [name.split(" ", 1)[1] for name in COMMANDS if name.startswith("bench ")]


def sections(text: str) -> list[tuple[str, list[str]]]:
    """(heading, body lines) of each section of a markdown page."""
    out: list[tuple[str, list[str]]] = []
    for line in text.splitlines():
        if _HEADING.match(line):
            out.append((line, []))
        elif out:
            out[-1][1].append(line)
    return out


def benches_without_table(text: str, names: list[str]) -> list[str]:
    """The bench names with no section headed `teleop bench NAME` that holds that command (a
    code line or inline code starting with it) and a table (a header row and its rule)."""
    missing = []
    for name in names:
        cmd = re.compile(rf"teleop bench {re.escape(name)}(?![\w-])")
        ok = False
        for heading, body in sections(text):
            if not cmd.search(heading):
                continue
            has_cmd = any(cmd.match(line.strip().strip("`$ ")) or
                          re.search(rf"`{cmd.pattern}[^`]*`", line) for line in body)
            has_table = any(_TABLE_RULE.match(line) for line in body)
            ok = ok or (has_cmd and has_table)
        if not ok:
            missing.append(name)
    return missing


# --- the checkers catch what they should -------------------------------------------------------

@pytest.mark.parametrize("line, what", [
    ("### Fifth pass, 2026-12-24: what was tried", "a numbered pass"),
    ("measured at revision 13e9fe2, with nice", "a revision"),
    ("A log that could be lost, fixed (`c53ffdf`, `4004821`).", "a commit hash"),
    ("the code at 0fe55ea and at head", "a commit hash"),
    ("`git archive 57c789c | tar -x -C /tmp/base`", "a commit hash"),
    ("## Status against the issue", "a status against an issue"),
    ("issue 14's targets after six passes", "this project's issue"),
    ("On the quiet VM, 2026-12-22 (load 0.3)", "a run date"),
    ("after = this branch, interleaved", "this session or branch"),
])
def test_checker_finds_each_diary_pattern(line, what):
    assert what in {w for _, w, _ in diary_lines(line)}, line


@pytest.mark.parametrize("line", [
    "The command runs in two passes: the probe, then the main pass.",
    "an arbitration id 0x7ff, a reply `0x0a1b2c3d`, upper-case 7FF1A2B",
    "the 16-byte MAC `3f9a2c0d5e7b8a1f4c6d0e2b9a8f7c1d` and the payload `0102a3b4c5d6e7f8`",
    "[the URDF](https://github.com/enactic/openarm_description/blob/af6f035/urdf/arm.xacro)",
    "a colour #4e79a7 and a float 1.234567e-05, J = 0.0018071 kg·m², 1000000 bit/s",
    "python-can PR #316, issue #249 (upstream sources)",
    "the pass-through Zenoh file; a test passes on the first attempt",
])
def test_checker_lets_legitimate_text_through(line):
    assert diary_lines(line) == []


def test_bench_checker_needs_a_heading_a_command_and_a_table():
    page = ("# Benchmarks\n\n## `teleop bench sim`\n\n    teleop bench sim --steps 10\n\n"
            "| a | b |\n| --- | --- |\n| 1 | 2 |\n\n"
            "## `teleop bench side`\n\n    teleop bench side\n\nno table here\n\n"
            "## `teleop bench link`\n\n| a |\n| --- |\n\n"
            "## `teleop bench log-extra`\n\n    teleop bench log-extra\n\n| a |\n| --- |\n")
    assert benches_without_table(page, ["sim", "side", "link", "log", "new"]) == \
        ["side", "link", "log", "new"]


# --- the repository ----------------------------------------------------------------------------

def test_benchmarks_page_is_short():
    n = len((ROOT / "docs" / "benchmarks.md").read_text(encoding="utf-8").splitlines())
    assert n <= BENCHMARKS_MAX_LINES, (f"docs/benchmarks.md has {n} lines (at most "
                                       f"{BENCHMARKS_MAX_LINES}): one current table per bench")


def test_benchmarks_page_has_a_table_for_each_bench_command():
    assert len(bench_names()) >= 6                      # the table is read, not empty
    missing = benches_without_table((ROOT / "docs" / "benchmarks.md").read_text(encoding="utf-8"),
                                    bench_names())
    assert not missing, ("docs/benchmarks.md has no section `teleop bench NAME` with its command "
                         f"and a table for: {missing}")


def test_no_doc_reads_as_a_diary():
    assert len(list(doc_texts(ROOT))) > 10              # the pages are read, not skipped
    bad = [f"{p.relative_to(ROOT)}:{n}: {what}: {hit!r}"
           for p, text in doc_texts(ROOT) for n, what, hit in diary_lines(text)]
    assert not bad, "docs/ is reference (history is in git):\n" + "\n".join(bad)
