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

# What `make test` may run two at a time (pytest-xdist, a file per worker) and what it runs one
# test at a time afterwards, alone on the machine's two cores.
# Pure modules: no process, socket, bus, thread or clock in them: numbers in, numbers out.
PURE_MODULES = frozenset({
    "test_coupled_arm", "test_delay_modes", "test_docs", "test_estimate_floor", "test_estimators",
    "test_mit_codec", "test_odrive_codec", "test_playout", "test_plot_motor_log",
    "test_realtime_runs", "test_side", "test_sim", "test_wire"})
# Real-time modules: a loop, a bus, a link or a drive against the clock, judged on what a stall of
# the host can change (a deadline, a reply timeout, a sync error, a safe-mode time). A test of
# another module that is one carries @pytest.mark.realtime itself; every other test (the pure
# ones, and the commands, files and processes that are judged on their output alone) runs in
# the parallel phase.
REALTIME_MODULES = frozenset({
    "test_can_arm", "test_can_arm_teleop", "test_can_check_bounds", "test_can_cli",
    "test_can_driver", "test_can_teleop", "test_can_udp", "test_deploy", "test_deploy_pairs",
    "test_emulation", "test_fault_pass_on", "test_handshake", "test_identify",
    "test_link_security", "test_link_zenoh", "test_log_schema", "test_mcaplog", "test_netns",
    "test_replay", "test_runtime_failures", "test_runtime_pair", "test_signals", "test_stop_hold",
    "test_thread_priority"})


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.stem in PURE_MODULES:
            item.add_marker(pytest.mark.pure)
        elif item.path.stem in REALTIME_MODULES:
            item.add_marker(pytest.mark.realtime)


@pytest.fixture(scope="session")
def default_demo(tmp_path_factory):
    """`teleop demo --json` as shipped (ASMADO, the paper's experiment, 9 s), run until one is
    within 25 % of the simulator (`demo_support.demo_matching`): (its summary, every attempt,
    its output directory). Shared by test_runtime_pair and test_replay."""
    from demo_support import demo_matching
    return demo_matching(tmp_path_factory.mktemp("default-demo"))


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
