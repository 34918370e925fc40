"""`teleop can identify`: the pure relay and fit, and the command against simulated drives with
known inertia and friction (both protocols), its bounds and its exit paths."""

from __future__ import annotations

import json
import signal
import threading
import time
import uuid

import numpy as np
import pytest

from common.cli.main import main
from common.config import load_config
from common.motors import identify as ident
from sim.drives.host import drive_class

SimMitMotor, SimOdrive = drive_class("mit"), drive_class("odrive")

pytestmark = pytest.mark.system

# (J kg·m², b N·m·s/rad, Fc N·m): a bare light rotor, a DM-J4310's own rotor through its gear,
# the paper's joint at the shipped scale, 5× it
PLANTS = [(2e-4, 0.002, 0.005), (1.8e-3, 0.01, 0.02), (0.0143, 0.03, 0.05), (0.07, 0.05, 0.1)]


def simulate(j: float, b: float, c: float, p: ident.RelayParams, seconds: float, dt=1e-3):
    """The relay on an exact plant (ZOH torque, fine Euler steps), sampled at each command."""
    x = v = 0.0
    st = ident.RelayState()
    rec = []
    sub = 20
    for i in range(int(seconds / dt)):
        t = i * dt
        st, tau = ident.relay_step(st, p, t, x, v)
        rec.append((t, tau, x, v))
        for _ in range(sub):
            h = dt / sub
            a = (tau - b * v - c * np.sign(v)) / j
            v += a * h
            x += v * h
    return np.array(rec)


@pytest.mark.parametrize("plant", PLANTS)
def test_relay_stays_inside_its_bounds_and_the_fit_is_exact(plant):
    j, b, c = plant
    p = ident.RelayParams(torque_nm=0.3, angle_rad=0.3, speed_rad_s=2.0, offset_nm=1.2 * c)
    probe = ident.Probe(1.2 * c, j)
    p = ident.main_pass(probe, p, 0.15, 0.3)
    r = simulate(j, b, c, p, 4.0)
    t, tau, x, v = r.T
    assert np.abs(x).max() <= 0.3 * 1.05 and np.abs(v).max() <= 2.0 * 1.1
    assert np.abs(tau).max() <= 0.3 + 1e-12
    f = ident.fit(t, tau, t, x, v)
    assert f.inertia_kg_m2 == pytest.approx(j, rel=0.01)
    assert f.damping_nm_s_rad == pytest.approx(b, rel=0.02)
    assert f.coulomb_nm == pytest.approx(c, rel=0.02)


def chan() -> str:
    return "id-" + uuid.uuid4().hex[:8]


def drive(proto: str, ch: str, plant, *sets: str):
    j, b, c = plant
    # a loaded 2-core host stalls threads for tens of ms now and then: the drive's and the
    # host's watchdogs are not what these tests are about
    cfg = load_config(None, [f'can.channel="{ch}"', f"can.sim.inertia_kg_m2={j}",
                             f"can.sim.damping_nm_s_rad={b}", f"can.sim.coulomb_nm={c}",
                             "can.sim.timeout_s=0.5", *sets])
    return (SimMitMotor if proto == "mit" else SimOdrive)(cfg)


def identify(ch: str, proto: str, *extra: str) -> int:
    # wide angle and modest speed bounds: a stall of the test process (the torque held
    # meanwhile) of up to ~0.4 s does not carry the joint past them
    return main(["can", "identify", "--yes", "--channel", ch, "--protocol", proto,
                 "--max-angle-deg", "60", "--max-speed-rad-s", "2",
                 "--set", "can.watchdog_timeout_s=0.3", "--set", "can.reply_timeout_s=0.05",
                 "--set", "can.max_missed_replies=200",
                 *extra])


def energised(d) -> bool:
    return bool(getattr(d, "enabled", False)) or getattr(d, "state", 1) != 1


def ends_disabled(d, within_s: float = 1.0) -> bool:
    """The drive is (or within a moment, once its thread has read the disable frames) off."""
    end = time.monotonic() + within_s
    while energised(d) and time.monotonic() < end:
        time.sleep(0.002)
    return not energised(d)


# The bare rotor (PLANTS[0]) is left to the exact relay test above: its time constants are a few
# ms, and with the simulated drive, the driver and the loop as threads of one Python process
# on a loaded 2-core host, the drive's replies then fall behind the commands.


# every joint on MIT (its 16-bit position and 12-bit velocity fields are the coarse ones), and
# ODrive's float32 feedback on the heaviest (8 s of the suite's time a case)
CASES = [("mit", PLANTS[1]), ("mit", PLANTS[2]), ("mit", PLANTS[3]), ("odrive", PLANTS[3])]


@pytest.mark.realtime
@pytest.mark.timeout(120)
@pytest.mark.parametrize("proto, plant", CASES, ids=["mit-dm4310", "mit-paper", "mit-5x",
                                                     "odrive-5x"])
def test_identify_recovers_the_drive_within_5_percent(capsys, proto, plant):
    # judged against the clock: the drive is a thread that runs its plant in real time, and a
    # stall of a loaded host leaves holes in the samples the fit reads (make realtime)
    ch = chan()
    with drive(proto, ch, plant) as d:
        # 8 s of excitation: the heavy joint's viscous term is small beside its Coulomb one at
        # the speeds its angle bound allows, and the 12-bit MIT velocity field is coarse
        assert identify(ch, proto, "--json", "--duration-s", "8") == 0
        rep = json.loads(capsys.readouterr().out)
        assert ends_disabled(d)
    j, b, c = plant
    assert rep["inertia_kg_m2"] == pytest.approx(j, rel=0.05)
    assert rep["damping_nm_s_rad"] == pytest.approx(b, rel=0.05)
    assert rep["coulomb_nm"] == pytest.approx(c, rel=0.05)
    bounds = rep["bounds"]
    assert rep["peak_angle_deg"] <= bounds["max_angle_deg"]
    assert rep["peak_speed_rad_s"] <= bounds["max_speed_rad_s"]
    assert rep["peak_torque_nm"] <= bounds["torque_nm"]
    assert rep["fit_rms"] < 0.05 * bounds["torque_nm"]


@pytest.mark.timeout(60)
def test_identify_prints_a_fragment_that_loads(capsys, tmp_path):
    ch = chan()
    with drive("mit", ch, PLANTS[2]) as d:
        assert identify(ch, "mit", "--duration-s", "2") == 0
        assert ends_disabled(d)                        # the normal exit path disables too
    frag = capsys.readouterr().out
    path = tmp_path / "motor.toml"
    path.write_text(frag)
    cfg = load_config(path)
    # [identified] in SI, and the nominal model derived from it: J = M · k_t · k_θ at the
    # shipped scale (how close J is to the drive's, a stall can change: the test above, in
    # make realtime)
    j = cfg.identified.inertia_kg_m2
    assert j > 0.0 and cfg.gains.derive == "identified"
    assert cfg.nominal.mass * 0.1 * 180 / np.pi == pytest.approx(j, rel=1e-9)


@pytest.mark.timeout(60)
def test_identify_does_not_start_on_a_range_mismatch(capsys):
    ch = chan()
    with drive("mit", ch, PLANTS[2], "can.t_max_nm=1.0", "can.max_torque_nm=1.0",
               'can.sim.registers="config"') as d:
        assert identify(ch, "mit") == 1
        out = capsys.readouterr().out
        assert out.startswith("identify: not started: drive register TMAX (RID 23) is 1")
        assert d.received == 0                       # no MIT frame was sent: nothing enabled


@pytest.mark.timeout(60)
def test_identify_refuses_torque_beyond_the_config(capsys):
    assert main(["can", "identify", "--channel", chan(), "--torque-nm", "5"]) == 2
    assert "--torque-nm 5.0: must be in (0, can.max_torque_nm = 2]" in capsys.readouterr().err


@pytest.mark.timeout(60)
@pytest.mark.parametrize("proto", ["mit", "odrive"])
def test_a_drive_fault_stops_it_and_the_motor_is_off(capsys, proto):
    ch = chan()
    with drive(proto, ch, PLANTS[2], 'can.sim.fault="error"', "can.sim.fault_after_s=1.0") as d:
        assert identify(ch, proto) == 1
        out = capsys.readouterr().out
        assert out.startswith("identify stopped, motor disabled:") and len(out.splitlines()) == 1
        assert ends_disabled(d)


@pytest.mark.timeout(60)
def test_ctrl_c_stops_it_and_the_motor_is_off(capsys):
    ch = chan()
    main_thread = threading.main_thread().ident
    with drive("mit", ch, PLANTS[2]) as d:
        seen = []
        t0 = time.monotonic()

        def interrupt():
            end = time.monotonic() + 10
            while not energised(d) and time.monotonic() < end:
                time.sleep(0.005)
            seen.append(energised(d))
            time.sleep(0.5)
            seen.append(round(time.monotonic() - t0, 3))
            signal.pthread_kill(main_thread, signal.SIGINT)
        # Ctrl-C as a terminal delivers it: a test run started in the background (`cmd &` in a
        # script) inherits SIGINT ignored, and Python then keeps it ignored
        before = signal.signal(signal.SIGINT, signal.default_int_handler)
        th = threading.Thread(target=interrupt)
        th.start()
        try:
            # a main pass far longer than the half second before the interrupt: an interrupt
            # that does not stop it shows as a 20-s run
            rc = identify(ch, "mit", "--duration-s", "20")
            ended = round(time.monotonic() - t0, 3)
        finally:
            th.join(timeout=15)
            signal.signal(signal.SIGINT, before)
        # energised when interrupted, and the interrupt (sent at seen[1] s) ended it
        assert rc == 130 and seen[:1] == [True], (rc, seen, ended)
        assert ends_disabled(d)


def test_a_fit_far_from_the_probe_is_no_fit():
    from common.motors.cli_identify import _check_against_probe
    probe = ident.Probe(0.02, 0.1)
    _check_against_probe(ident.Fit(0.07, 1.1, 0.02, 0.001, 50), probe)
    for j in (4e-10, 0.5):
        with pytest.raises(ValueError, match="not within 4× of the probe"):
            _check_against_probe(ident.Fit(j, 1.1, 0.02, 0.001, 50), probe)
