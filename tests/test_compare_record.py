"""`teleop compare --json` against its recording (tests/data/compare.json).

The recording is what the paper's experiment gave before the project's moves and the compiled
core; a change that alters a metric shows here. The comparison is within 1e-9 relative, not
byte for byte: the batch runs on numpy, whose kernels (AVX2, AVX-512) differ between CPUs in the
last unit of a float, and over a 20 000-step run such differences reach about 1e-12 of a metric
(the largest seen here between the AVX-512 and AVX2 kernels: 6e-16). A change of the equations moves a metric
by far more than 1e-9.
"""

import json
import math
import subprocess
from pathlib import Path

import pytest

from conftest import teleop_cmd

pytestmark = pytest.mark.system

RECORDED = Path(__file__).parent / "data" / "compare.json"
REL = 1e-9


def test_compare_json_is_its_recording():
    out = subprocess.run([*teleop_cmd(), "compare", "--json"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert_is_recording(json.loads(out.stdout), json.loads(RECORDED.read_text()))


def assert_is_recording(got: dict, want: dict) -> None:
    """Every estimator's metrics within REL of the recording; the rest equal."""
    assert got.keys() == want.keys()
    for est, metrics in want.items():
        assert got[est].keys() == metrics.keys(), est
        for name, value in metrics.items():
            g = got[est][name]
            if isinstance(value, float):
                assert math.isclose(g, value, rel_tol=REL, abs_tol=1e-15), (est, name, g, value)
            else:
                assert g == value, (est, name)
