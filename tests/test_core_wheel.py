"""`pip wheel .` makes an abi3 wheel that runs where there is no Rust.

The wheel is built from this tree, installed without its dependencies into a fresh venv whose
PATH has no cargo, and runs `teleop compare --json`, which must give the recording of
tests/data/compare.json. The dependencies come from this venv's site-packages (a .pth line),
so the test needs no network and no download; this tree itself is kept off the new venv's path,
so what runs is the wheel's code and the wheel's compiled core.
"""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

from test_compare_record import RECORDED, assert_is_recording

pytestmark = pytest.mark.system

ROOT = Path(__file__).resolve().parent.parent


def test_the_wheel_is_abi3_and_runs_teleop_compare_without_cargo(tmp_path):
    bin_dir = str(Path(sys.executable).parent)
    # maturin in this venv (the test extra): no isolated build env to download
    isolation = [] if shutil.which("maturin", path=bin_dir) is None else ["--no-build-isolation"]
    b = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q",
                        "--disable-pip-version-check", *isolation, "-w", str(tmp_path / "dist")],
                       capture_output=True, text=True, timeout=600,
                       env=dict(os.environ, PATH=f"{bin_dir}:{os.environ.get('PATH', '')}"))
    assert b.returncode == 0, b.stderr[-3000:]
    (whl,) = (tmp_path / "dist").glob("teleop-*.whl")
    assert whl.name.endswith("-cp311-abi3-linux_x86_64.whl"), whl.name
    names = zipfile.ZipFile(whl).namelist()
    assert "common/_core.abi3.so" in names and "sim/data/arm7.urdf" in names
    assert not any(n.startswith(("tests/", "common/core/")) for n in names)

    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    i = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps",
                        "--no-index", "-q", "--disable-pip-version-check", str(whl)],
                       capture_output=True, text=True, timeout=300)
    assert i.returncode == 0, i.stderr[-3000:]
    site = Path(subprocess.check_output([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                        text=True).strip())
    here = sysconfig.get_paths()["purelib"]
    # this venv's packages (their own .pth files too: Pinocchio's), less this tree (editable)
    (site / "zz_deps.pth").write_text(
        f"import site, sys; site.addsitedir({here!r}); "
        f"sys.path[:] = [p for p in sys.path if p.rstrip('/') != {str(ROOT)!r}]\n")
    env = {"PATH": f"{env_dir / 'bin'}:/usr/bin:/bin", "HOME": str(tmp_path), "LANG": "C.UTF-8"}
    assert subprocess.run(["sh", "-c", "command -v cargo rustc"], env=env).returncode != 0
    where = subprocess.run([str(py), "-c", "import common, common._core as c; print(common.__file__); "
                            "print(c.__file__)"], capture_output=True, text=True, env=env,
                           cwd=tmp_path, timeout=60)
    assert where.returncode == 0, where.stderr
    assert all(line.startswith(str(env_dir)) for line in where.stdout.split()), where.stdout

    out = subprocess.run([str(env_dir / "bin" / "teleop"), "compare", "--json"], capture_output=True,
                         text=True, env=env, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert_is_recording(json.loads(out.stdout), json.loads(RECORDED.read_text()))
