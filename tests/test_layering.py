"""The layout's rules, read from the code itself (the AST, not a grep):

- `common/` is the ground both sides stand on: it imports nothing above it (`transport`,
  `sim`, `master_side`, `slave_side`), at module level or inside a function;
- a module uses only the public names of another: no `from x import _name` and no
  `module._name` of an imported module (a name another module needs is public). The one
  private module is the compiled core's binding, `common._core` (an extension module is named
  so by convention, as pydantic's `_pydantic_core`): only the modules that wrap it import it,
  those of `common/control/` and the codecs it holds (each motor protocol's `codec.py`, and
  `transport/wire.py`).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.pure

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "transport", "sim", "master_side", "slave_side")
ABOVE_COMMON = ("transport", "sim", "master_side", "slave_side")
CONTROL = ROOT / "common" / "control"        # the modules that wrap the compiled core
CODECS = ROOT / "common" / "motors" / "protocols"     # .../NAME/codec.py wrap its CAN codecs
WIRE = ROOT / "transport" / "wire.py"


def wraps_core(path: Path) -> bool:
    """Whether a module is one of the compiled core's wrappers."""
    return (path.parent == CONTROL or path == WIRE
            or (path.name == "codec.py" and path.parent.parent == CODECS))


def modules(root: Path = ROOT):
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            yield path


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def upward_imports(path: Path, tree: ast.AST) -> list[str]:
    """Where a module of common/ imports a package above it."""
    out = []
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        out += [f"{path.relative_to(ROOT)}:{node.lineno}: imports {n}"
                for n in names if n.split(".")[0] in ABOVE_COMMON]
    return out


def private_uses(path: Path, tree: ast.AST) -> list[str]:
    """Where a module takes another project module's private name (the standard library's and
    other libraries' are theirs to judge)."""
    out, imported_modules = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.split(".")[0] not in PACKAGES:
                continue
            for a in node.names:
                if (node.module, a.name) == ("common", "_core") and wraps_core(path):
                    continue
                if _private(a.name):
                    out.append(f"{path.relative_to(ROOT)}:{node.lineno}: "
                               f"from {node.module} import {a.name}")
                elif a.name[:1].islower():
                    imported_modules.add(a.asname or a.name)     # may be a module
        elif isinstance(node, ast.Import):
            imported_modules.update((a.asname or a.name).split(".")[0] for a in node.names
                                    if a.name.split(".")[0] in PACKAGES)
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and _private(node.attr)
                and isinstance(node.value, ast.Name) and node.value.id in imported_modules):
            out.append(f"{path.relative_to(ROOT)}:{node.lineno}: {node.value.id}.{node.attr}")
    return out


def _trees():
    for path in modules():
        yield path, ast.parse(path.read_text(), filename=str(path))


def test_the_checkers_find_what_they_look_for(tmp_path):
    src = ("from sim.batch.models import plant_params\nimport transport.link\n"
           "from common.log.mcaplog import _encode\nfrom common.log import mcaplog\n"
           "x = mcaplog._gate\ny = self._own\nimport os\nos._exit(0)\n"
           "from argparse import _SubParsersAction\nfrom common import _core\n")
    tree = ast.parse(src)
    path = ROOT / "common" / "example.py"
    assert len(upward_imports(path, tree)) == 2
    got = private_uses(path, tree)
    # the compiled core's binding, outside common/control/, is a private use too
    assert len(got) == 3 and "import _encode" in got[0] and "import _core" in got[1], got
    assert "mcaplog._gate" in got[2], got
    assert len(private_uses(CONTROL / "example.py", tree)) == 2
    for wrapper in (CODECS / "mit" / "codec.py", WIRE):
        assert len(private_uses(wrapper, tree)) == 2
    assert len(private_uses(CODECS / "mit" / "driver.py", tree)) == 3


def test_common_imports_nothing_above_it():
    bad = [line for path, tree in _trees() if path.relative_to(ROOT).parts[0] == "common"
           for line in upward_imports(path, tree)]
    assert not bad, "\n".join(bad)


def test_no_module_takes_another_modules_private_name():
    bad = [line for path, tree in _trees() for line in private_uses(path, tree)]
    assert not bad, "\n".join(bad)
