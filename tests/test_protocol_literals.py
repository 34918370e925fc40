"""No code outside a motor protocol's package names a protocol or a vendor in a string literal:
shared code asks the registry (`common.motors.protocols`) and never branches on a name.

What is checked: every module of the project's packages (common, transport, sim, master_side,
slave_side) outside ``common/motors/protocols/NAME/``, parsed, and every string constant in it
whose whole value is a protocol's name (the registry's keys) or a vendor's (`VENDORS`), in any
case: a comparison, a dict key, an argparse ``choices=`` or ``default=``, a set or tuple to test
membership in, an argument. One file is allowed them: the registry module itself, whose table
is the one line per protocol.

What is not: docstrings, comments (not in the AST) and sentences (help texts, messages, config
docs) that mention a protocol among other words; they describe, they do not branch, and a
literal that branches is always the bare name. Nor tests/: a test picks what it runs by name,
as a config file does (`actuator.kind = "mit"`), which is the registry's public face.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from common.motors.protocols import PROTOCOLS

pytestmark = pytest.mark.pure

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "transport", "sim", "master_side", "slave_side")
PROTOCOL_DIR = ROOT / "common" / "motors" / "protocols"
REGISTRY = PROTOCOL_DIR / "__init__.py"
VENDORS = ("damiao", "cubemars", "katz", "myactuator")
NAMES = frozenset(n.lower() for n in (*PROTOCOLS, *VENDORS))


def docstrings(tree: ast.AST) -> set[int]:
    """ids of the constants that are a module's, class's or function's docstring."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def literals(source: str) -> list[tuple[int, str]]:
    """(line, value) of each string constant naming a protocol or vendor, docstrings aside."""
    tree = ast.parse(source)
    skip = docstrings(tree)
    return sorted((node.lineno, node.value) for node in ast.walk(tree)
            if isinstance(node, ast.Constant) and isinstance(node.value, str)
            and node.value.strip().lower() in NAMES and id(node) not in skip)


def shared_modules() -> list[Path]:
    out = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            inside = PROTOCOL_DIR in path.parents and path.parent != PROTOCOL_DIR
            if not inside and path != REGISTRY:
                out.append(path)
    return out


def test_the_checker_finds_each_kind_of_literal_and_skips_docstrings():
    src = '''"""The mit and odrive protocols: "mit" in a docstring is prose."""
def f(kind, p):
    """For "damiao"."""
    if kind == "mit":
        pass
    table = {"odrive": 1}
    p.add_argument("--protocol", choices=("mit", "odrive"), default="ODrive",
                   help="mit or odrive")
    return kind in ("cubemars",)
'''
    assert literals(src) == [(4, "mit"), (6, "odrive"), (7, "ODrive"), (7, "mit"), (7, "odrive"),
                             (9, "cubemars")]


def test_the_walk_covers_the_shared_code_and_leaves_the_packages_out():
    mods = {p.relative_to(ROOT).as_posix() for p in shared_modules()}
    assert {"common/actuator.py", "common/config/can.py", "common/motors/busload.py",
            "sim/drives/host.py"} <= mods
    assert not any(m.startswith("common/motors/protocols/") for m in mods)
    assert len(mods) > 50


def test_no_protocol_or_vendor_literal_outside_its_package():
    found = [f"{path.relative_to(ROOT)}:{line}: {value!r}"
             for path in shared_modules() for line, value in literals(path.read_text())]
    assert not found, ("a protocol or vendor named outside its package (ask "
                       "common.motors.protocols instead):\n" + "\n".join(found))
