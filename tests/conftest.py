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
