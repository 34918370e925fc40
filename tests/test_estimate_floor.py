"""The floor study's pieces: the Kalman gains it puts in the observer's place, the resolution it
reads off a sensor, and that it leaves the project's observer as it found it."""

import dataclasses
import math

import numpy as np
import pytest

import sim.batch.experiment as ex
from common.cli.main import main
from common.config import load_config
from common.control.state_estimate import state_estimate_params
from sim.studies.estimate_floor import (force_fed_observer, kalman_gains, kalman_observer,
                                position_resolution_deg, study_rows)

pytestmark = pytest.mark.pure

DT = 0.001
A22, A23 = 1.0 - DT * 0.04 / 0.0025, DT / 0.0025


def _riccati_residual(K, r, q_d):
    A = np.array([[1.0, DT, 0.0], [0.0, A22, A23], [0.0, 0.0, 1.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    Q = np.diag([0.0, 0.0, q_d])
    # the steady-state a-priori covariance P⁻ solves P⁻ = A (I − K C) P⁻ Aᵀ + Q with
    # K = P⁻ Cᵀ / (C P⁻ Cᵀ + r); iterate that map from scratch, independently of the code
    P = np.eye(3)
    for _ in range(20_000):
        Kp = P @ C.T / ((C @ P @ C.T)[0, 0] + r)
        P = A @ (np.eye(3) - Kp @ C) @ P @ A.T + Q
    Kp = P @ C.T / ((C @ P @ C.T)[0, 0] + r)
    return np.asarray(K) - Kp[:, 0]


@pytest.mark.parametrize("q_d", [1e-4, 1.0])
def test_kalman_gains_are_the_riccati_fixed_point_and_stable(q_d):
    r = (360.0 / 16384) ** 2 / 12
    K = kalman_gains(A22, A23, DT, r, q_d)
    np.testing.assert_allclose(_riccati_residual(K, r, q_d), 0.0, atol=1e-6 * max(map(abs, K)))
    A = np.array([[1.0, DT, 0.0], [0.0, A22, A23], [0.0, 0.0, 1.0]])
    ev = np.linalg.eigvals((np.eye(3) - np.array([K]).T @ np.array([[1.0, 0.0, 0.0]])) @ A)
    assert np.all(np.abs(ev) < 1.0)


def test_more_force_noise_means_a_faster_observer():
    r = (360.0 / 131072) ** 2 / 12
    slow, fast = kalman_gains(A22, A23, DT, r, 1e-6), kalman_gains(A22, A23, DT, r, 1.0)
    assert all(f > s for f, s in zip(fast, slow))


def test_position_resolution_is_the_coarser_of_count_and_field():
    assert position_resolution_deg(load_config()) == 0.0
    assert position_resolution_deg(load_config(overrides=["measurement.preset=encoder14"])) \
        == pytest.approx(360.0 / 16384)
    # the DM-J4310's rotor counts 0.0022° at the joint, but its 16-bit field over ±12.5 rad
    q = position_resolution_deg(load_config(overrides=["measurement.preset=mit-dm-j4310"]))
    assert q == pytest.approx(2 * 12.5 / 65535 * 180 / math.pi)


def test_kalman_observer_swaps_the_gains_for_its_runs_only():
    cfg = load_config(overrides=["measurement.preset=encoder14"])
    before = state_estimate_params(cfg, DT)
    with kalman_observer(1e-4):
        inside = ex.state_estimate_params(cfg, DT)
    assert ex.state_estimate_params is state_estimate_params
    assert (inside.a22, inside.b2) == (before.a22, before.b2)
    assert inside.l1 != before.l1


def test_force_fed_observer_drives_the_estimate_with_the_estimators_force():
    # the crate's own test checks the fed observer's prediction by hand
    # (side.rs: a_force_fed_observer_predicts_the_motion_the_estimated_force_drives); here,
    # that the study's switch reaches its runs only, and changes them
    cfg = load_config(overrides=["measurement.preset=encoder17", "estimator.kind=dob",
                                 "sim.duration_s=6"])
    plain = ex.run_batch([cfg])[0].metrics
    with force_fed_observer():
        assert ex.FORCE_FED_OBSERVER
        fed = ex.run_batch([cfg])[0].metrics
    assert not ex.FORCE_FED_OBSERVER
    assert fed["force_estimation_error_rms"] != plain["force_estimation_error_rms"]
    assert ex.run_batch([cfg])[0].metrics == plain


def test_bad_override_is_one_line_and_exit_2(capsys):
    assert main(["study", "floor", "delay", "--set", "env.stiffness=-5"]) == 2
    err = capsys.readouterr().err
    assert "env.stiffness" in err and "Traceback" not in err


def _sync_ratio(row):
    return row["asmado"]["max_sync_error_deg"] / row["dob"]["max_sync_error_deg"]


@pytest.mark.slow
def test_the_observers_lag_not_the_sensors_noise_takes_asmados_sync_lead():
    # behind the presets' 10 Hz observer the lead is gone on a position with no quantisation to
    # speak of, and it is there on a 2^17 encoder read through its own filtered difference
    (lagged,) = study_rows("lag", [], values=(10,))
    (raw,) = study_rows("resolution", [], values=(131072,))
    assert all(r[k]["stable"] for r in (lagged, raw) for k in ("dob", "asmado"))
    assert _sync_ratio(lagged) > 0.7
    assert _sync_ratio(raw) < 0.5
