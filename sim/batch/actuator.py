"""The simulated plant behind the actuator interface, for the master and slave processes.

Each tick the process reads the measured state and commands a force; the command is held over one
period and the true plant is integrated over it by the control core (`common/core/src/plant.rs`,
the batch simulator's own plant and sensor), so a real-time run advances the plant exactly like
the in-process simulator. When the loop misses deadlines (`skipped`) the plant goes on over them
under the last command, as a real motor would: the two processes' plants stay on one wall-clock
time axis whatever each loop misses. The master's plant is pushed by the operator model, the
slave's by the wall. The experiment clock (the operator's profile) starts at
`start_experiment()`; before it, the plant still integrates but the profile stays at t = 0.
"""

from __future__ import annotations

import math
import time

from common.actuator import ActuatorBase, Feedback
from common.config import Config
from common.control import batch as core

from sim.batch.models import joint_lanes, measure_params, operator_params, plant_params, wall_params


def joint_plant(cfg: Config, role: str, lanes: int = 1) -> core.Plant:
    """The crate's plant of `lanes` joints of this side's configuration: the master's pushed by
    the operator, the slave's by the wall."""
    master = role == "master"
    return joint_lanes(plant_params(cfg), lanes, cfg.sim.integrator, cfg.sim.substeps,
                       operator_params(cfg) if master else None, None if master else wall_params(cfg))


def joint_sensor(cfg: Config, x: float = 0.0, v: float = 0.0) -> core.Sensor:
    """The crate's sensor of one joint of this configuration (`measurement`), from the true
    state (x, v)."""
    mp = measure_params(cfg)
    return core.Sensor(mp.quantized, mp.fields, mp.delay_samples, float(mp.resolution_deg),
                       float(mp.alpha), float(mp.p_max_deg), float(mp.v_max_dps), x, v)


class SimActuator(ActuatorBase):
    """A simulated joint: the true plant (1), its environment and its measurement."""

    def __init__(self, cfg: Config, role: str):
        self.name = f"sim-{role}"
        self.role = role
        self.dt = cfg.runtime.period_s
        self.plant = joint_plant(cfg, role)
        self.x = 0.0
        self.v = 0.0
        self.t = 0.0
        self.clock_running = False
        self.enabled = False
        self.u = 0.0
        self.sensor = joint_sensor(cfg, self.x, self.v)
        self.x1, self.x2 = self.sensor.measure(self.x, self.v, self.dt)

    def start_experiment(self) -> None:
        self.clock_running = True

    def enable(self) -> None:
        self.enabled = True

    def disable(self) -> None:
        self.enabled = False

    def read(self) -> Feedback:
        return Feedback(self.x1, self.x2, math.nan, time.perf_counter_ns(), True)

    def command(self, u: float) -> None:
        self.u = u if self.enabled else 0.0
        self._hold(1)

    def skipped(self, periods: int) -> None:
        # the plant lives in wall time, as a motor does: over the deadlines the loop missed it
        # kept the last command, and the operator's profile went on
        self._hold(periods)

    def _hold(self, periods: int) -> None:
        for _ in range(periods):
            # before the experiment starts the profile time stays at 0 but the plant still moves
            running = self.clock_running
            self.x, self.v = self.plant.step1(self.x, self.v, float(self.u), self.t, self.dt, 1,
                                              not running)
            if running:
                self.t += self.dt
            self.x1, self.x2 = self.sensor.measure(self.x, self.v, self.dt)

    def truth(self) -> dict[str, float]:
        f, xh = self.plant.force1(self.x, self.v, self.t)
        return {"x": self.x, "v": self.v, "f_ext": f,
                "x_h": xh if self.role == "master" else math.nan, "t": self.t}


def make_sim_actuator(cfg: Config, role: str) -> SimActuator:
    return SimActuator(cfg, role)
