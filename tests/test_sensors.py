"""Real sensors: measurement presets, the sensor model, the real joint, the state estimates."""

import dataclasses
import math

import numpy as np
import pytest

from slave_side.role import SLAVE
from common.config import MEASUREMENT_PRESETS, MeasurementConfig, load_config, with_overrides
from common.control.side import side_init, side_params, side_step
from oracles.state_estimate import KINDS, luenberger_init, luenberger_step, levant_init, levant_step
from common.control.state_estimate import make_state_estimate, state_estimate_params
from common.errors import ConfigError
from common.motors.protocols.mit.codec import PROFILES, f2u, u2f
from common.packet import Packet
from sim.batch.experiment import batch_plant, run_batch
from common.control import batch as core
from sim.batch.actuator import joint_sensor
from sim.batch.models import (DEG_PER_RAD, integrate, measure_params,
                        operator_force, operator_params, plant_params, wall_force,
                        wall_params)

pytestmark = pytest.mark.system


# -- presets ------------------------------------------------------------------------------------

def test_exact_preset_is_the_dataclass_default():
    defaults = {f.name: f.default for f in dataclasses.fields(MeasurementConfig)}
    for k, v in MEASUREMENT_PRESETS["exact"].items():
        assert defaults[k] == v, k
    for name, table in MEASUREMENT_PRESETS.items():
        assert set(table) == set(defaults) - {"preset"}, name


def test_preset_fills_keys_and_explicit_keys_win():
    c = load_config(overrides=["measurement.preset=mit-dm-j4310", "measurement.delay_samples=3"])
    assert c.measurement.fields == "dm-j4310" and c.measurement.gear_ratio == 10.0
    assert c.measurement.delay_samples == 3
    # switching preset on a resolved config: the old preset's values go, the explicit one stays
    d = with_overrides(c, ["measurement.preset=encoder17"])
    assert d.measurement.counts_per_rev == 131072 and d.measurement.fields == "none"
    assert d.measurement.gear_ratio == 1.0 and d.measurement.delay_samples == 3
    e = with_overrides(load_config(), ["measurement.preset=encoder14"])
    assert e.measurement.mode == "quantized"
    assert e.measurement.state_estimate == MEASUREMENT_PRESETS["encoder14"]["state_estimate"]


def test_unknown_preset_names_the_key():
    with pytest.raises(ConfigError, match="measurement.preset.*encoder14"):
        load_config(overrides=["measurement.preset=encoder12"])


# -- sensor model -------------------------------------------------------------------------------

def mit_field(x: float, span: float, bits: int) -> float:
    """The crate's sensor with the MIT reply's fields alone (16 bits for a position, 12 for a
    velocity): x through the field over ±span."""
    p_span, v_span = (span, 1.0) if bits == 16 else (1.0, span)
    y1, y2 = core.Sensor(False, True, 0, 1.0, 1.0, p_span, v_span, 0.0, 0.0).measure(
        x if bits == 16 else 0.0, x if bits == 12 else 0.0, 0.001)
    return y1 if bits == 16 else y2


def test_mit_field_decodes_as_the_codec_does():
    rng = np.random.default_rng(3)
    lim = PROFILES["dm-j4310"].limits
    for x in rng.uniform(-14.0, 14.0, 200):
        want = u2f(f2u(x, -lim.p_max, lim.p_max, 16), -lim.p_max, lim.p_max, 16)
        assert mit_field(x, lim.p_max, 16) == pytest.approx(want, abs=1e-12)
    for v in rng.uniform(-35.0, 35.0, 200):
        want = u2f(f2u(v, -lim.v_max, lim.v_max, 12), -lim.v_max, lim.v_max, 12)
        assert mit_field(v, lim.v_max, 12) == pytest.approx(want, abs=1e-12)


def test_dm_j4310_preset_resolution_fields_and_age():
    cfg = load_config(overrides=["measurement.preset=mit-dm-j4310"])
    mp = measure_params(cfg)
    assert mp.resolution_deg == pytest.approx(360.0 / (16384 * 10))
    p_lsb = 2 * 12.5 * DEG_PER_RAD / 65535
    sensor = joint_sensor(cfg)            # the crate's (common/core/src/plant.rs)
    outs = []
    for n in range(50):
        x = 1.0 + 0.5 * n          # deg
        y1, y2 = sensor.measure(x, 0.0, 0.001)
        outs.append((x, y1, y2))
        assert type(y1) is float and type(y2) is float
    for n in range(1, 50):          # one sample old, then truncated to the 16-bit field
        x_prev, y1 = outs[n - 1][0], outs[n][1]
        assert -p_lsb - mp.resolution_deg / 2 - 1e-9 <= y1 - x_prev <= mp.resolution_deg / 2 + 1e-9
    # the velocity is the drive's filtered difference through the 12-bit field: near 500 deg/s
    v_lsb = 2 * 30.0 * DEG_PER_RAD / 4095
    assert outs[-1][2] == pytest.approx(500.0, abs=5 * v_lsb)


def test_real_joint_terms_are_off_by_default_and_act_when_set():
    assert plant_params(load_config()) == plant_params(load_config(
        overrides=["plant.viscous_extra=0", "plant.force_coeff_error=0", "plant.cogging=0"]))
    pp = plant_params(load_config(overrides=["plant.viscous_extra=0.01", "plant.force_coeff_error=0.1",
                                             "plant.cogging=0.05", "plant.cogging_period_deg=0.5"]))
    assert pp.damping == pytest.approx(0.05) and pp.force_coeff == pytest.approx(1.1)
    cfg = load_config(overrides=["plant.cogging=0.05", "plant.cogging_period_deg=0.43",
                                 "plant.coulomb=0.1"])
    pp, op, wp = plant_params(cfg), operator_params(cfg), wall_params(cfg)
    sp = batch_plant([cfg] * 3)        # the crate's: 3 masters, then their 3 slaves
    x = np.array([1.0, 2.5, 4.0, 2.99, 3.05, 3.2])
    v = np.array([0.5, -3.0, 10.0, 20.0, -1.0, 0.0])
    u = np.array([0.1, -0.2, 0.3, 1.0, -1.0, 0.0])
    xn, vn = sp.step(x, v, u, 6.3, 0.001)
    for i in range(6):
        f = (lambda a, b, t: operator_force(op, a, b, t)) if i < 3 else (lambda a, b, t: wall_force(wp, a, b))
        xr, vr = integrate(pp, float(x[i]), float(v[i]), float(u[i]), f, 6.3, 0.001, 2, "rk4")
        assert xn[i] == pytest.approx(xr, rel=1e-12, abs=1e-12)
        assert vn[i] == pytest.approx(vr, rel=1e-12, abs=1e-12)


def test_model_error_scales_the_nominal_model_only():
    from common.control.estimators import estimator_params
    ep = estimator_params(load_config(overrides=["nominal.model_error=0.2"]))
    assert ep.mass == pytest.approx(0.003) and ep.damping == pytest.approx(0.048)
    assert plant_params(load_config(overrides=["nominal.model_error=0.2"])).mass == 0.0025


# -- state estimates ----------------------------------------------------------------------------

def test_luenberger_error_poles_are_where_configured():
    dt = 0.001
    cfg = load_config(overrides=["measurement.observer_bandwidth_hz=25"])
    p = state_estimate_params(cfg, dt)
    A = np.array([[1.0, dt, 0.0], [0.0, p.a22, p.a23], [0.0, 0.0, 1.0]])
    L = np.array([[p.l1], [p.l2], [p.l3]])
    ev = np.linalg.eigvals((np.eye(3) - L @ np.array([[1.0, 0.0, 0.0]])) @ A)
    np.testing.assert_allclose(np.abs(ev), math.exp(-2 * math.pi * 25 * dt), rtol=1e-3)


def test_luenberger_has_no_velocity_bias_under_a_constant_force():
    dt = 0.001
    cfg = load_config(overrides=["measurement.preset=encoder17"])
    p = state_estimate_params(cfg, dt)
    pp = plant_params(cfg)
    x = v = 0.0
    s = luenberger_init(p, 0.0, 0.0)
    res = 360.0 / 131072
    u, f_ext = 0.5, -0.3              # a push against a steady contact force
    for n in range(1500):
        y = round(x / res) * res
        s, x1, x2 = luenberger_step(p, s, y, 0.0, u if n else 0.0, dt)
        x, v = integrate(pp, x, v, u, lambda a, b, t: f_ext, n * dt, dt, 4, "rk4")
    assert x2 == pytest.approx(v, rel=0.01)
    assert s.d == pytest.approx(f_ext, abs=0.02)


def test_state_estimates_agree_on_floats_and_arrays():
    dt = 0.001
    cfg = load_config(overrides=["measurement.preset=encoder14"])
    p = state_estimate_params(cfg, dt)
    ys = 0.3 * np.sin(np.arange(300) * 0.02)
    for init, step in ((luenberger_init, luenberger_step), (levant_init, levant_step)):
        sf, sa = init(p, 0.0, 0.0), init(p, np.zeros(2), np.zeros(2))
        for y in ys:
            sf, xf, vf = step(p, sf, float(y), 0.0, 0.1, dt)
            sa, xa, va = step(p, sa, np.full(2, y), np.zeros(2), np.full(2, 0.1), dt)
            assert type(vf) is float
            assert va[0] == pytest.approx(vf, rel=1e-12, abs=1e-12)


def test_levant_differentiates_a_sine():
    dt = 0.001
    p = state_estimate_params(load_config(overrides=["measurement.levant_accel_bound=200"]), dt)
    s = levant_init(p, 0.0, 0.0)
    errs = []
    for n in range(3000):
        t = n * dt
        s, _, v = levant_step(p, s, 10.0 * math.sin(2 * t), 0.0, 0.0, dt)
        errs.append(v - 20.0 * math.cos(2 * t))
    assert max(abs(e) for e in errs[1000:]) < 1.5          # 20 deg/s amplitude


def test_exact_side_step_is_the_step_without_a_state_estimate():
    cfg = load_config()
    assert make_state_estimate(cfg.measurement.state_estimate).name == "measured"
    p = side_params(cfg, SLAVE)
    bare = dataclasses.replace(p, se=None, sp=None)
    sa, sb = side_init(p, 0.0, 0.0), side_init(bare, 0.0, 0.0)
    remote = Packet(0.5, 1.0, -0.2, 0.0, 0.0, 0.0)
    for n in range(200):
        x1, x2 = 0.01 * n, 0.3 * math.sin(0.05 * n)
        sa, oa = side_step(p, sa, x1, x2, remote, 0.001)
        sb, ob = side_step(bare, sb, x1, x2, remote, 0.001)
        assert oa == ob


def test_side_step_runs_the_presets_state_estimate():
    # the slave side on its plant, pulled toward a master held at 2 deg: the packet's velocity
    # is the observer's, close to the true one, while the sensor only gives counts
    cfg = load_config(overrides=["measurement.preset=encoder14"])
    p = side_params(cfg, SLAVE)
    pp = plant_params(cfg)
    res = 360.0 / 16384
    s = side_init(p, 0.0, 0.0)
    x = v = 0.0
    remote = Packet(2.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    errs, speeds = [], []
    for n in range(1500):
        s, o = side_step(p, s, round(x / res) * res, 0.0, remote, 0.001)
        errs.append(o.packet.x2 - v)
        speeds.append(abs(v))
        x, v = integrate(pp, x, v, o.u, lambda a, b, t: 0.0, n * 0.001, 0.001, 2, "rk4")
    assert max(speeds) > 5.0
    assert max(abs(e) for e in errs[300:]) <= 0.2 * max(speeds)


# -- what the estimate buys on the presets (short runs: the contact starts at about 5.5 s) --

PRESETS = ("encoder14", "encoder17", "mit-dm-j4310")


@pytest.fixture(scope="module")
def preset_runs():
    keys = [("exact", k, "default") for k in ("dob", "asmado")]
    keys += [(p, k, se) for p in PRESETS for k in ("dob", "asmado") for se in ("default", "measured")]
    keys += [(p, "asmado", "paper") for p in PRESETS]
    cfgs = []
    for p, k, se in keys:
        ov = [f"measurement.preset={p}", f"estimator.kind={k}", "sim.duration_s=7"]
        if se == "measured":
            ov.append(f"measurement.state_estimate={se}")
        elif se == "paper":      # the paper's sign terms, no dead zone
            ov += ["measurement.sigma_dead_zone_dps=0", "measurement.chi_boundary_layer_dps=0"]
        cfgs.append(load_config(overrides=ov))
    return {key: r.metrics for key, r in zip(keys, run_batch(cfgs))}


@pytest.mark.parametrize("preset", PRESETS)
def test_the_state_estimate_brings_dob_within_10x_of_exact(preset_runs, preset):
    exact = preset_runs[("exact", "dob", "default")]["force_estimation_error_rms"]
    m = preset_runs[(preset, "dob", "default")]
    assert m["stable"]
    assert m["force_estimation_error_rms"] <= 10 * exact


@pytest.mark.parametrize("preset", PRESETS)
def test_the_state_estimate_takes_the_noise_out_of_asmado(preset_runs, preset):
    est = preset_runs[(preset, "asmado", "default")]
    raw = preset_runs[(preset, "asmado", "measured")]
    assert est["stable"] and raw["stable"]
    assert est["force_estimation_error_rms"] <= 0.2 * raw["force_estimation_error_rms"]
    assert est["chattering"] <= 0.05 * raw["chattering"]


@pytest.mark.parametrize("kind", ["dob", "asmado"])
def test_modelled_friction_is_added_back_to_the_force_value(kind):
    # a free joint sliding under a constant push: the lumped estimate is the friction, the
    # external force (what u_f must be) is zero
    from common.control.estimators import estimator_params, make_estimator
    cfg = load_config(overrides=["plant.coulomb=0.2", "nominal.coulomb=0.2"])
    ep, est, pp = estimator_params(cfg), make_estimator(kind), plant_params(cfg)
    x = v = 0.0
    s = est.init(ep, x, v)
    for n in range(2000):
        o = est.output(ep, s, x, v)
        s = est.update(ep, s, o, x, v, 0.5, 0.001)
        x, v = integrate(pp, x, v, 0.5, lambda a, b, t: 0.0, n * 0.001, 0.001, 2, "rk4")
    assert v == pytest.approx((0.5 - 0.2) / 0.04)
    assert o.t_hat == pytest.approx(-0.2, abs=0.02)
    assert o.u_f == pytest.approx(0.0, abs=0.02)


def test_simulated_mit_drive_reads_its_rotor_encoder():
    import can
    from sim.drives.host import drive_class
    SimMitMotor = drive_class("mit")
    cfg = load_config(overrides=["measurement.preset=mit-dm-j4310", "can.sim.timeout_s=0"])
    bus = can.Bus(interface="virtual", channel="test-sensors-sim-mit", receive_own_messages=False)
    try:
        drive = SimMitMotor(cfg, bus=bus)
        res = 360.0 / (16384 * 10)
        drive.v = 50.0
        t = drive.t_last
        for n in range(1, 400):              # coasting: v decays as exp(−B/M t)
            drive._advance(t + n * 0.00025)
        p_rad, v_rad_s = drive.drive_state()
        x_deg = p_rad * DEG_PER_RAD
        assert x_deg == pytest.approx(round(drive.x / res) * res, abs=1e-9)
        assert x_deg != drive.x
        assert v_rad_s * DEG_PER_RAD == pytest.approx(drive.v, abs=2.0)
        assert exact_drive_state(drive) != (p_rad, v_rad_s)
    finally:
        bus.shutdown()


def exact_drive_state(drive):
    from common.motors.driver import to_drive
    p, v, _ = to_drive(drive.c, drive.x, drive.v, 0.0)
    return p, v


@pytest.mark.parametrize("preset", PRESETS)
def test_asmado_keeps_a_sync_lead_over_dob_on_the_estimate(preset_runs, preset):
    # the part of the paper's ranking that holds on these sensors (docs/real-sensors.md)
    dob = preset_runs[(preset, "dob", "default")]["max_sync_error_deg"]
    asmado = preset_runs[(preset, "asmado", "default")]["max_sync_error_deg"]
    assert asmado < dob


@pytest.mark.parametrize("preset", PRESETS)
def test_dead_zone_and_chi_layer_quiet_asmado_on_the_estimate(preset_runs, preset):
    # the presets' dead zone on σ and layer on χ: half the chattering of the paper's sign terms
    # on the same estimate or less, no more force noise (on 2^17 the two are level), the sync
    # lead over DOB kept (the test above; docs/real-sensors.md)
    d = preset_runs[(preset, "asmado", "default")]
    paper = preset_runs[(preset, "asmado", "paper")]
    assert d["stable"]
    assert d["chattering"] <= 0.5 * paper["chattering"]
    assert d["force_estimation_error_rms"] <= 1.05 * paper["force_estimation_error_rms"]


# -- the dead zone, the layer and the estimate's consumers ---------------------------------------

def _asmado_params(**kw):
    from common.control.estimators import EstimatorParams
    return EstimatorParams(**kw)


def test_sigma_dead_zone_silences_the_assist_inside_it():
    from common.control.estimators import AsmadoState, asmado_output
    p = _asmado_params(sigma_dead_zone=0.5)
    ed_coef = p.mass * p.slope - p.damping
    for ed, want_sigma in ((0.3, 0.0), (-0.5, 0.0), (0.8, 0.3), (-2.0, -1.5)):
        s = AsmadoState(0.0, 0.0, 0.0, 0.0, 0.0, 0.01)
        o = asmado_output(p, s, 0.0, ed)                     # e = 0, ė = ed
        assert o.sigma == pytest.approx(want_sigma)
        sw = 0.0 if want_sigma == 0.0 else math.copysign(1.0, want_sigma)
        assert o.u_c == pytest.approx(0.01 * sw + p.reach_gain * want_sigma + ed_coef * ed)


def test_dead_zone_and_chi_layer_agree_on_floats_and_arrays():
    from common.control.estimators import asmado_init, asmado_output, asmado_update
    pf = _asmado_params(sigma_dead_zone=0.25, chi_boundary_layer=2.0)
    pa = _asmado_params(sigma_dead_zone=np.array([0.25, 0.0]), chi_boundary_layer=np.array([2.0, 0.0]))
    p0 = _asmado_params()
    rng = np.random.default_rng(5)
    xs, vs, us = (np.cumsum(rng.normal(0, 0.01, 300)), rng.normal(0, 1.0, 300),
                  rng.normal(0, 0.5, 300))
    sf, s0, sa = asmado_init(pf, 0.0, 0.0), asmado_init(p0, 0.0, 0.0), asmado_init(pa, np.zeros(2), np.zeros(2))
    for x, v, u in zip(xs, vs, us):
        x, v, u = float(x), float(v), float(u)
        of, o0 = asmado_output(pf, sf, x, v), asmado_output(p0, s0, x, v)
        oa = asmado_output(pa, sa, np.full(2, x), np.full(2, v))
        np.testing.assert_allclose([a[0] for a in oa], list(of), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose([a[1] for a in oa], list(o0), rtol=1e-12, atol=1e-12)
        sf, s0 = asmado_update(pf, sf, of, x, v, u, 0.001), asmado_update(p0, s0, o0, x, v, u, 0.001)
        sa = asmado_update(pa, sa, oa, np.full(2, x), np.full(2, v), np.full(2, u), 0.001)
    assert sf != s0            # the layer and the dead zone act


def test_estimate_feeding_the_estimators_only_keeps_the_measurement_for_the_law():
    cfg = load_config(overrides=["measurement.preset=encoder14", "measurement.estimate_feeds=estimators"])
    both = load_config(overrides=["measurement.preset=encoder14"])
    p, q = side_params(cfg, SLAVE), side_params(both, SLAVE)
    s, t = side_init(p, 0.0, 0.0), side_init(q, 0.0, 0.0)
    se_init, se_step = KINDS[p.se.name]          # the oracle's (tests/oracles/state_estimate.py)
    obs = se_init(p.sp, 0.0, 0.0)
    remote = Packet(0.5, 1.0, -0.2, 0.0, 0.0, 0.0)
    for n in range(100):
        x1, x2 = 0.022 * (n // 10), 3.0 * math.sin(0.05 * n)
        obs, xe1, xe2 = se_step(p.sp, obs, x1, x2, s.last[2] if s.last else 0.0, p.dt)
        want = p.est.output(p.ep, s.est, xe1, xe2)
        s, o = side_step(p, s, x1, x2, remote, 0.001)
        t, r = side_step(q, t, x1, x2, remote, 0.001)
        assert (o.packet.x1, o.packet.x2) == (x1, x2)       # the law and the packet: measured
        assert o.est == want                                 # the estimator: the estimate
        assert s.last[:2] == (xe1, xe2)
    assert r.packet.x2 != x2 and o.u != r.u


def test_the_mit_fields_are_at_the_ranges_the_config_packs_with():
    """A file that sets its drive's ranges (can.v_max_rad_s, can.p_max_rad: the drive's VMAX and
    PMAX registers) reads through fields over those ranges when measurement.fields is its
    can.profile; another profile's fields keep that profile's ranges."""
    base = ['measurement.fields="dm-j4310"']
    factory = measure_params(load_config(None, base))
    shipped_cfg = load_config(None, [*base, "can.v_max_rad_s=10", "can.p_max_rad=6"])
    shipped = measure_params(shipped_cfg)
    other = measure_params(load_config(None, ['measurement.fields="dm-j6006"', "can.v_max_rad_s=10"]))
    lim = PROFILES["dm-j4310"].limits
    assert factory.v_max_dps == pytest.approx(lim.v_max * DEG_PER_RAD)
    assert shipped.v_max_dps == pytest.approx(10 * DEG_PER_RAD)
    assert shipped.p_max_deg == pytest.approx(6 * DEG_PER_RAD)
    assert other.v_max_dps == pytest.approx(PROFILES["dm-j6006"].limits.v_max * DEG_PER_RAD)
    # a velocity between two steps of the shipped field reads its lower step, not the factory's
    v = 1.3 * 2 * 10 * DEG_PER_RAD / 4095 + 0.2
    got = joint_sensor(shipped_cfg, 0.0, v).measure(0.0, v, 1e-3)[1]     # the crate's sensor
    assert v - 2 * 10 * DEG_PER_RAD / 4095 < got <= v
