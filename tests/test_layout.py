"""docs/design.md lists every module of the project: a module counts as listed where its path
appears (`sim/batch/models.py`), or where its file name appears in a table row whose first cell
names its folder (`common/control/` … `side.py`)."""

import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.pure

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "transport", "sim", "master_side", "slave_side")


def modules(root: Path) -> list[str]:
    """Every module under the project's packages, as a path from the root; `__init__.py` aside."""
    return sorted(p.relative_to(root).as_posix() for top in PACKAGES
                  for p in (root / top).rglob("*.py")
                  if p.name != "__init__.py" and "__pycache__" not in p.parts)


def listed(doc: str) -> set[str]:
    """The module paths a design document names."""
    names = set(re.findall(r"[\w/]+/\w+\.py", doc))
    for row in doc.splitlines():
        cells = row.strip().strip("|").split(" | ")
        if not row.lstrip().startswith("|") or len(cells) < 2:
            continue
        for folder in re.findall(r"`([\w/]+/)`", cells[0]):
            names |= {folder + f for f in re.findall(r"`(\w+\.py)`", row)}
    return names


def missing(root: Path) -> list[str]:
    doc = (root / "docs" / "design.md").read_text(encoding="utf-8")
    return [m for m in modules(root) if m not in listed(doc)]


def test_design_md_lists_every_module():
    gone = missing(ROOT)
    assert not gone, ("docs/design.md does not list these modules (add each to the module "
                      "table of its folder): " + ", ".join(gone))


def test_the_check_names_a_module_the_list_misses(tmp_path):
    for path in ("common/control/side.py", "common/control/law.py", "sim/batch/models.py",
                 "sim/can_side.py", "transport/wire.py", "sim/batch/__init__.py"):
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text("")
    for top in PACKAGES:
        (tmp_path / top).mkdir(exist_ok=True)
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "design.md").write_text(
        "| folder | what |\n| --- | --- |\n| [`common/control/`](x) | `side.py` (the step) |\n"
        "| `sim/` | `models.py` sits in sim/batch/, not here |\n\n"
        "The wire format is [`transport/wire.py`](../transport/wire.py).\n", encoding="utf-8")
    # law.py has no row; models.py is named in the row of another folder; can_side.py nowhere
    assert missing(tmp_path) == ["common/control/law.py", "sim/batch/models.py", "sim/can_side.py"]
