"""Master and slave as two real processes over Zenoh on loopback, against the simulator."""

import json
import subprocess

import pytest

from conftest import teleop_cmd


def demo(tmp_path, *sets, duration=9):
    r = subprocess.run([*teleop_cmd(), "demo", "--json", "--duration", str(duration), "--out", str(tmp_path),
                        *sum((["--set", s] for s in sets), [])],
                       capture_output=True, text=True, timeout=duration + 120)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout)


@pytest.mark.parametrize("kind", ["dob", "asmado"])
def test_two_processes_match_the_simulator_at_the_measured_delay(tmp_path, kind):
    d = demo(tmp_path, f"estimator.kind={kind}")
    two, inp = d["two_process"], d["in_process"]
    assert two["stable"] and inp["stable"]
    # the contact at t ≈ 6 s is inside the 9 s window: the error is the contact transient's
    assert two["max_sync_error_deg"] > 0.003
    assert abs(two["max_sync_error_deg"] - inp["max_sync_error_deg"]) <= 0.25 * inp["max_sync_error_deg"]
    for role in ("master", "slave"):
        lp = d["loop"][role]
        assert lp["ticks"] > 8000 and "p99" in lp["period_jitter_us"]
    assert d["link"]["delay_samples_used_in_process"]["m2s"] >= 1   # two loops: at least a sample


def test_injected_10ms_delay_is_measured_and_matches_the_delayed_simulation(tmp_path):
    d = demo(tmp_path, "estimator.kind=dob", "link.delay_ms=10")
    ow = d["link"]["one_way_delay_ms"]
    for direction in ("m2s", "s2m"):
        assert 10.0 <= ow[direction]["p50_ms"] <= 12.5, ow
    assert d["link"]["delay_samples_used_in_process"]["m2s"] in (10, 11, 12)
    two, inp = d["two_process"], d["in_process"]
    assert two["stable"] and inp["stable"]
    assert abs(two["max_sync_error_deg"] - inp["max_sync_error_deg"]) <= 0.25 * inp["max_sync_error_deg"]
