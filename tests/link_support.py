"""Shared by the link tests: leak checks and bounded child processes."""

import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from transport import zenoh_link
from transport.link import open_links

HERE = Path(__file__).parent
CHILD_TIMEOUT_S = 60


class Children:
    """Child processes of one test; each must end by itself within its timeout."""

    def __init__(self):
        self.procs: list[subprocess.Popen] = []

    def start(self, script: str, *args: str) -> subprocess.Popen:
        p = subprocess.Popen([sys.executable, str(HERE / script), *args],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             cwd=HERE.parent)
        self.procs.append(p)
        return p

    @staticmethod
    def result(p: subprocess.Popen, timeout: float = CHILD_TIMEOUT_S) -> dict:
        out, err = p.communicate(timeout=timeout)
        assert p.returncode == 0, f"child exited {p.returncode}: {err[-2000:]}"
        return json.loads(out.strip().splitlines()[-1])

    def leftovers(self) -> list[subprocess.Popen]:
        left = [p for p in self.procs if p.poll() is None]
        for p in left:
            p.kill()
            p.communicate()
        return left


@pytest.fixture
def children():
    c = Children()
    yield c
    left = c.leftovers()
    assert not left, f"test leaked {len(left)} child process(es): {[p.args for p in left]}"


@pytest.fixture(autouse=True)
def no_leaks():
    """Fail a test that leaves a link, a Zenoh session or a zenoh callback thread behind."""
    yield
    links = open_links()
    for ln in links:
        ln.close()
    assert not links, f"test leaked open links: {links}"
    assert zenoh_link.open_sessions() == 0, "test leaked a Zenoh session"
    for t in threading.enumerate():
        if "pyo3" in t.name:
            t.join(timeout=2.0)
    stuck = [t.name for t in threading.enumerate() if "pyo3" in t.name and t.is_alive()]
    assert not stuck, f"zenoh callback threads still running: {stuck}"
