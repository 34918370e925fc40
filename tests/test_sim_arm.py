"""A side's simulated joints (`sim.batch.actuator.SimActuator`: the lanes of one crate plant
with their sensors, `SimJoints`, one call a tick) against the joints one by one (`OneJoint`
behind `JointsActuator`: a one-lane `Plant.step1`, `Sensor.measure` and `Plant.force1` on
floats each, three calls a joint), through the experiment's start, commands, missed deadlines
and a disable."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.actuator import ActuatorBase, Feedback, JointsActuator, open_actuator
from common.config import joint_configs, load_config, with_overrides
from sim.batch.actuator import SimActuator, joint_plant, joint_sensor
from sim.batch.arm import arm_overrides

pytestmark = pytest.mark.pure

# the sensor presets: exact, quantised with the filtered velocity, through the MIT reply's fields
# two samples late
SENSORS = {
    "exact": [],
    "quantized": ["measurement.mode=quantized"],
    "mit-fields": ["measurement.preset=mit-dm-j4310", "measurement.delay_samples=2"],
}
# the lanes run each one-lane plant's and sensor's arithmetic in its order (plant.rs), so they
# agree to the last bits; 1e-12 relative leaves room for a kernel's last bit only
TOL = dict(rtol=1e-12, atol=1e-12)
# the operator pushes within the run's 1.8 s of experiment (Table I's starts at 4 s)
PUSH = ["operator.kind=constant", "operator.target_deg=3.0", "operator.start_s=0.05",
        "operator.stop_s=1.0"]


class OneJoint(ActuatorBase):
    """The reference: one joint's plant and sensor, each period a call of each on floats."""

    def __init__(self, cfg, role):
        self.name, self.role, self.dt = f"sim-{role}", role, cfg.runtime.period_s
        self.plant, self.sensor = joint_plant(cfg, role), joint_sensor(cfg)
        self.x = self.v = self.t = self.u = 0.0
        self.running = self.enabled = False
        self.x1, self.x2 = self.sensor.measure(0.0, 0.0, self.dt)

    def start_experiment(self):
        self.running = True

    def enable(self):
        self.enabled = True

    def disable(self):
        self.enabled = False

    def read(self):
        return Feedback(self.x1, self.x2, math.nan, 0, True)

    def command(self, u):
        self.u = u if self.enabled else 0.0
        self.skipped(1)

    def skipped(self, periods):
        for _ in range(periods):
            self.x, self.v = self.plant.step1(self.x, self.v, float(self.u), self.t, self.dt, 1,
                                              not self.running)
            if self.running:
                self.t += self.dt
            self.x1, self.x2 = self.sensor.measure(self.x, self.v, self.dt)

    def truth(self):
        f, xh = self.plant.force1(self.x, self.v, self.t)
        return {"x": self.x, "v": self.v, "f_ext": f,
                "x_h": xh if self.role == "master" else math.nan, "t": self.t}


def run_both(new, old, n, ticks=2000, seed=0):
    """Both through the same ticks: the experiment starts at 200, a few deadlines are missed,
    the side disables at 1800; each tick's reading and truth compared. The largest |x| and
    |f_ext| seen."""
    rng = np.random.default_rng(seed)
    for a in (new, old):
        a.enable()
    moved = pushed = 0.0
    for k in range(ticks):
        if k == 200:
            for a in (new, old):
                a.start_experiment()
        if k % 97 == 13:
            for a in (new, old):
                a.skipped(1 + k % 4)
        if k == ticks - 200:
            for a in (new, old):
                a.disable()       # the command is 0 from here on
        fn, fo = new.read(), old.read()
        for got, want in zip(fn[:3], fo[:3]):
            if n == 1:
                assert isinstance(got, float)
            else:
                assert isinstance(got, np.ndarray) and got.dtype == np.float64 and got.shape == (n,)
                assert got.flags.c_contiguous
            np.testing.assert_allclose(got, want, **TOL)
        assert fn.fresh and fo.fresh and fn.fault == fo.fault == ""
        tn, to = new.truth(), old.truth()
        assert tn.keys() == to.keys()
        for key in tn:
            if isinstance(to[key], float) and math.isnan(to[key]):
                assert isinstance(tn[key], float) and math.isnan(tn[key])   # a slave's x_h
            else:
                np.testing.assert_allclose(tn[key], to[key], **TOL)
        # a side's command: pushing each joint into its wall (3 deg × its scale), and noise
        u = -0.2 * (np.asarray(fn.position) - 4.0) - 0.002 * np.asarray(fn.velocity) \
            + 0.05 * rng.standard_normal(n)
        for a in (new, old):
            a.command(float(u[0]) if n == 1 else u.copy())
        moved = max(moved, float(np.max(np.abs(tn["x"]))))
        pushed = max(pushed, float(np.max(np.abs(tn["f_ext"]))))
    new.close()
    old.close()
    return moved, pushed


@pytest.mark.parametrize("sensor", list(SENSORS))
@pytest.mark.parametrize("role", ["master", "slave"])
@pytest.mark.parametrize("n", [1, 8])
def test_the_sides_joints_move_as_each_joint_alone(n, sensor, role):
    cfg = with_overrides(load_config(), (arm_overrides(n) if n > 1 else []) + SENSORS[sensor] + PUSH)
    new = open_actuator("sim", cfg, role)
    assert isinstance(new, SimActuator) and new.n == n
    if n == 1:
        old = OneJoint(cfg, role)
    else:
        old = JointsActuator([OneJoint(jc, role) for jc in joint_configs(cfg)])
        assert new.name == old.name
    moved, pushed = run_both(new, old, n, seed=n)
    assert moved > 1.0 and pushed > 0.01      # the operator or the wall pushed the joints


def test_an_arm_with_a_rough_joint_moves_as_each_joint_alone():
    # Coulomb friction and cogging on one joint take every lane through the general path
    cfg = with_overrides(load_config(), ["joints=3", "measurement.mode=realistic", "joint=[{plant.coulomb"
                                         "=0.02, plant.cogging=0.003}, {operator.scale=0.5}, {}]"] + PUSH)
    new = open_actuator("sim", cfg, "master")
    old = JointsActuator([OneJoint(jc, "master") for jc in joint_configs(cfg)])
    moved, pushed = run_both(new, old, 3)
    assert moved > 1.0 and pushed > 0.01


def test_a_wrong_number_of_commands_is_refused():
    act = open_actuator("sim", with_overrides(load_config(), arm_overrides(3)), "slave")
    act.enable()
    with pytest.raises(ValueError, match="2 commands for 3 joints"):
        act.command(np.zeros(2))


@pytest.mark.parametrize("n", [1, 3])
def test_the_status_line_reads_a_simulated_sides_temperature_as_none(n):
    # the console's status line asks an actuator and its `joints` for a drive temperature; a
    # simulated side has none (a crate object under that name once broke a terminal's run)
    from common.runtime.console import drive_temperature
    act = open_actuator("sim", with_overrides(load_config(), arm_overrides(n) if n > 1 else []),
                        "master")
    assert math.isnan(drive_temperature(act))
