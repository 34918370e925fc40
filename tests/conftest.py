import os
import secrets
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# one ephemeral link key per test run, inherited by every process the tests start
# (transport.auth: a side reachable beyond loopback does not start without one)
os.environ.setdefault("TELEOP_LINK_KEY", secrets.token_hex(32))

# Each test module says what it is with a module-level `pytestmark` holding one of these phases:
# - pure: no process, socket, bus, thread or clock in it: numbers in, numbers out;
# - system: real processes, buses, links and files, judged on what a stall of the host cannot
#   change (coupled, logged, replayed, refused, disabled, stopped, exit codes);
# - realtime: a figure against a clock bound (a two-process run within 25 % of the simulator,
#   deadlines, reply times); run by `make realtime` only.
# A test of a pure or system module that compares against the clock carries
# @pytest.mark.realtime itself. A module without a phase is refused at collection, so that a new
# one cannot land in a phase by default.
PHASES = ("pure", "system", "realtime")


def _module_phases(module) -> set[str]:
    marks = getattr(module, "pytestmark", [])
    marks = marks if isinstance(marks, list) else [marks]
    return {m.name for m in marks if getattr(m, "name", None) in PHASES}


def pytest_configure(config):
    import realtime_runs
    # `make realtime` selects the realtime tests: its runs are repeated and judged
    expr = config.getoption("markexpr", "") or ""
    realtime_runs.JUDGING = "realtime" in expr and "not realtime" not in expr


def pytest_terminal_summary(terminalreporter):
    import realtime_runs
    if realtime_runs.TABLE:
        terminalreporter.section("real-time comparisons: each figure beside its bound")
        for line in realtime_runs.table_lines():
            terminalreporter.write_line(line)


def pytest_collection_modifyitems(config, items):
    refused = sorted({item.path.name for item in items
                      if item.module is not None and len(_module_phases(item.module)) != 1})
    if refused:
        raise pytest.UsageError(
            f"{', '.join(refused)}: a test module declares exactly one phase, "
            f"`pytestmark = pytest.mark.<{'|'.join(PHASES)}>` (tests/conftest.py)")


@pytest.fixture(scope="session")
def default_demo(tmp_path_factory, worker_id):
    """`teleop demo --json` as shipped (ASMADO, the paper's experiment, 9 s), run until one is
    within 25 % of the simulator (`demo_support.demo_matching`): (its summary, every attempt,
    its output directory). Shared by test_runtime_pair and test_replay, and run once for the
    whole session: the first worker to need it runs it under a lock, the others read its result
    (pytest-xdist's way of sharing a session fixture between workers)."""
    import fcntl
    import pickle
    from demo_support import demo_matching
    base = tmp_path_factory.getbasetemp()
    root = base.parent if worker_id != "master" else base
    with open(root / "default-demo.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = root / "default-demo.pickle"
        if done.exists():
            return pickle.loads(done.read_bytes())
        out = root / "default-demo"
        out.mkdir(exist_ok=True)
        got = demo_matching(out)
        done.write_bytes(pickle.dumps(got))
        return got


@pytest.fixture(scope="session")
def compare_results():
    """The four estimators on the reference experiment, recorded (shared by several tests)."""
    from common.config import load_config
    from sim.commands.compare import compare
    return compare(load_config(), record=True)


def teleop_cmd():
    exe = Path(sys.executable).with_name("teleop")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "common.cli.main"]


@pytest.fixture
def procs():
    """Every process a test starts; whatever is still alive at the end is killed (its group)."""
    from sim.drives.pair import kill_group
    started: list = []
    yield started
    for p in started:
        if p.poll() is None:
            kill_group(p)
