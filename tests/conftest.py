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

# Modules with no process, socket, bus, thread or clock in them: numbers in, numbers out. `make
# test` runs them two at a time (pytest-xdist, a file per worker), then everything else one test
# at a time, so nothing that measures real time shares the two cores with a second test.
PURE_MODULES = frozenset({
    "test_coupled_arm", "test_delay_modes", "test_docs", "test_estimate_floor", "test_estimators",
    "test_mit_codec", "test_odrive_codec", "test_playout", "test_plot_motor_log", "test_side",
    "test_sim", "test_wire"})


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.stem in PURE_MODULES:
            item.add_marker(pytest.mark.pure)


@pytest.fixture(scope="session")
def compare_results():
    """The four estimators on the reference experiment, recorded (shared by several tests)."""
    from common.config import load_config
    from sim.cli_compare import compare
    return compare(load_config(), record=True)


def teleop_cmd():
    exe = Path(sys.executable).with_name("teleop")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "common.cli.main"]


@pytest.fixture
def procs():
    """Every process a test starts; whatever is still alive at the end is killed (its group)."""
    from sim.can_pair import kill_group
    started: list = []
    yield started
    for p in started:
        if p.poll() is None:
            kill_group(p)
