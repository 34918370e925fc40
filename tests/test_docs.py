"""The README and docs/ stay a guide that works in a clone: every relative link and image
resolves to a file of the repository (and an anchor to a heading of its page), the README stays
short, names the Makefile's commands, and lists every `teleop` subcommand.

The checkers take a root directory, so the first tests show on small trees that each one does
catch what it is meant to catch; the last ones run them on the repository itself.
"""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

import pytest

from common.cli.main import COMMANDS

pytestmark = pytest.mark.pure

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 200

_FENCE = re.compile(r"^\s*(```|~~~)")
_INLINE_CODE = re.compile(r"`[^`\n]*`")
# [text](target) and ![alt](target); the target ends at whitespace (an optional "title" follows)
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_REF_DEF = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$")
_HEADING = re.compile(r"^\s{0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
_EXTERNAL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")       # http:, https:, mailto:, …


def markdown_files(root: Path) -> list[Path]:
    files = [root / "README.md"] if (root / "README.md").exists() else []
    return files + sorted((root / "docs").rglob("*.md"))


def _prose_lines(text: str):
    """(line number, line) outside fenced code blocks, with inline code blanked out."""
    fenced = False
    for n, line in enumerate(text.splitlines(), 1):
        if _FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            yield n, _INLINE_CODE.sub("", line)


def links(text: str) -> list[tuple[int, str]]:
    """(line, target) of every inline link, image and reference definition in prose."""
    out = []
    for n, line in _prose_lines(text):
        out += [(n, m.group(1)) for m in _LINK.finditer(line)]
        m = _REF_DEF.match(line)
        if m:
            out.append((n, m.group(1)))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)   # a link in a heading: its text
    text = text.replace("`", "").replace("*", "").strip().lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(text: str) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    fenced = False
    for line in text.splitlines():
        if _FENCE.match(line):
            fenced = not fenced
            continue
        m = None if fenced else _HEADING.match(line)
        if m:
            s = slug(m.group(2))
            k = seen.get(s, 0)
            out.add(s if k == 0 else f"{s}-{k}")
            seen[s] = k + 1
    return out


def broken_links(root: Path) -> list[str]:
    """Every relative link of README.md and docs/**/*.md that does not resolve inside root."""
    root = root.resolve()
    bad = []
    for md in markdown_files(root):
        text = md.read_text(encoding="utf-8")
        for n, target in links(text):
            where = f"{md.relative_to(root)}:{n}: {target}"
            if _EXTERNAL.match(target) or target.startswith("//"):
                continue
            path_part, _, anchor = target.partition("#")
            dest = (md.parent / unquote(path_part)).resolve() if path_part else md
            if not dest.is_relative_to(root):
                bad.append(f"{where} (outside the repository)")
            elif not dest.exists():
                bad.append(f"{where} (no such file)")
            elif anchor and dest.suffix == ".md" and dest.is_file():
                if unquote(anchor).lower() not in anchors(dest.read_text(encoding="utf-8")):
                    bad.append(f"{where} (no heading with this anchor)")
    return bad


def command_table_names(readme: str) -> set[str]:
    """The subcommands named in the first column of the table under the README's
    "## Commands" heading: `teleop NAME ...` in back-ticks, NAME one or two words."""
    m = re.search(r"^## Commands\s*$(.*?)(?=^## |\Z)", readme, re.M | re.S)
    if not m:
        return set()
    names = set()
    for line in m.group(1).splitlines():
        if not line.lstrip().startswith("|"):
            continue
        first = line.strip().strip("|").split(" | ")[0]
        for code in re.findall(r"`teleop ([^`]*)`", first):
            words = code.split()
            plain = [w for w in words[:2] if re.fullmatch(r"[a-z][a-z-]*", w)]
            if len(plain) == 2 and " ".join(plain) in COMMANDS:
                names.add(" ".join(plain))
            elif plain:
                names.add(plain[0])
    return names


# --- the checkers catch what they should -------------------------------------------------------

def _tree(tmp_path: Path, readme: str, docs: dict[str, str] | None = None) -> Path:
    (tmp_path / "docs").mkdir()
    (tmp_path / "README.md").write_text(readme, encoding="utf-8")
    for name, text in (docs or {}).items():
        p = tmp_path / "docs" / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
    return tmp_path


def test_checker_accepts_links_that_resolve(tmp_path):
    root = _tree(tmp_path, "See [design](docs/design.md#the-loop) and ![fig](docs/img/a.png).\n"
                 "[web](https://example.org) and [here](#intro).\n\n# Intro\n",
                 {"design.md": "# Design\n\n## The loop\n\nBack to [README](../README.md).\n",
                  "img/a.png": ""})
    assert broken_links(root) == []


def test_checker_finds_a_missing_file_an_image_and_a_path_outside(tmp_path):
    root = _tree(tmp_path, "[spec](../shared/spec/ASMADO.md)\n![fig](docs/img/none.png)\n",
                 {"a.md": "[gone](b.md) and [ref]\n\n[ref]: c/d.md\n"})
    bad = broken_links(root)
    assert any("../shared/spec/ASMADO.md (outside" in b for b in bad)
    assert any("docs/img/none.png (no such file)" in b for b in bad)
    assert any("a.md:1: b.md (no such file)" in b for b in bad)
    assert any("c/d.md (no such file)" in b for b in bad)
    assert len(bad) == 4


def test_checker_finds_an_anchor_without_heading(tmp_path):
    root = _tree(tmp_path, "[x](docs/a.md#the-loop) [y](docs/a.md#logs-and-replay) [z](#nowhere)\n",
                 {"a.md": "# A\n\n## The loop\n\n## Logs, and replay\n"})
    bad = broken_links(root)
    assert len(bad) == 1 and "#nowhere" in bad[0]


def test_checker_ignores_links_in_code(tmp_path):
    root = _tree(tmp_path, "`[a](missing.md)`\n\n```\n[b](missing.md)\n```\n")
    assert broken_links(root) == []


def test_command_table_parser_reads_single_and_group_names():
    readme = ("## Commands\n\n| command | what |\n| --- | --- |\n"
              "| `teleop sim [--json]` | one run |\n| `teleop bench sim` / `teleop bench link` | b |\n"
              "\n## Next\n| `teleop demo` | not in the command table |\n")
    assert command_table_names(readme) == {"sim", "bench sim", "bench link"}


# --- the repository ----------------------------------------------------------------------------

def test_every_link_in_readme_and_docs_resolves():
    bad = broken_links(ROOT)
    assert not bad, "links that do not resolve in a clone:\n" + "\n".join(bad)


def test_readme_is_short():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n < README_MAX_LINES, f"README.md has {n} lines; move detail into docs/"


def test_readme_names_the_makefile_commands():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
    for target in ("demo", "test", "realtime", "bench"):
        assert f"make {target}" in readme
        assert re.search(rf"^{target}:", makefile, re.M), f"Makefile has no '{target}' target"


def test_command_table_lists_every_subcommand_and_only_those():
    names = command_table_names((ROOT / "README.md").read_text(encoding="utf-8"))
    missing = sorted(set(COMMANDS) - names)
    unknown = sorted(names - set(COMMANDS))
    assert not missing, f"subcommands missing from README's command table: {missing}"
    assert not unknown, f"README's command table names commands teleop does not have: {unknown}"


@pytest.mark.parametrize("page", ["design.md", "results.md", "benchmarks.md", "delay-modes.md",
                                  "wire.md", "two-machines.md", "motors-can.md", "spec/ASMADO.md",
                                  "spec/CAN.md"])
def test_readme_links_each_docs_page(page):
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert f"(docs/{page}" in readme, f"README does not link docs/{page}"
