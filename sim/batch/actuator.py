"""The simulated plant behind the actuator interface, for the master and slave processes.

Each tick the process reads the measured state and commands a force; the command is held over one
period and the true plant is integrated over it by the control core (`common/core/src/plant.rs`,
the batch simulator's own plant and sensor), so a real-time run advances the plant exactly like
the in-process simulator. When the loop misses deadlines (`skipped`) the plant goes on over them
under the last command, as a real motor would: the two processes' plants stay on one wall-clock
time axis whatever each loop misses. The master's plant is pushed by the operator model, the
slave's by the wall. The experiment clock (the operator's profile) starts at
`start_experiment()`; before it, the plant still integrates but the profile stays at t = 0.

An arm's joints (`joints` > 1, each with its own configuration: `joint_configs`) are the lanes of
one crate plant with their sensors (`common.control.batch.SimJoints`), so a tick is one call for
the command and one for the truth whatever the joints; one joint is the same on floats.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from common.actuator import ActuatorBase, Feedback
from common.config import Config, joint_configs
from common.control import batch as core

from sim.batch.models import (OPERATOR_FIELDS, PLANT_FIELDS, WALL_FIELDS, joint_lanes, measure_params,
                              operator_params, plant_params, wall_params)

SENSOR_FIELDS = ("resolution_deg", "alpha", "p_max_deg", "v_max_dps")


def _over_joints(params: list[Any], fields: tuple[str, ...]) -> Any:
    """The first joint's parameters with each of `fields` an array over the joints (a float at
    one joint)."""
    if len(params) == 1:
        return params[0]
    return dataclasses.replace(params[0], **{f: np.array([getattr(p, f) for p in params], dtype=float)
                                             for f in fields})


def joint_plant(cfg: Config, role: str, lanes: int = 1) -> core.Plant:
    """The crate's plant of `lanes` joints of this side's configuration: the master's pushed by
    the operator, the slave's by the wall."""
    return _plant([cfg], role, lanes)


def _plant(cfgs: list[Config], role: str, lanes: int) -> core.Plant:
    """The crate's plant of the joints of `cfgs` (one configuration: `lanes` such joints)."""
    master = role == "master"
    env = ([operator_params(c) for c in cfgs], OPERATOR_FIELDS) if master else \
        ([wall_params(c) for c in cfgs], WALL_FIELDS)
    env_p = _over_joints(*env)
    return joint_lanes(_over_joints([plant_params(c) for c in cfgs], PLANT_FIELDS), lanes,
                       cfgs[0].sim.integrator, cfgs[0].sim.substeps,
                       env_p if master else None, None if master else env_p)


def joint_sensor(cfg: Config, x: float = 0.0, v: float = 0.0) -> core.Sensor:
    """The crate's sensor of one joint of this configuration (`measurement`), from the true
    state (x, v)."""
    mp = measure_params(cfg)
    return core.Sensor(mp.quantized, mp.fields, mp.delay_samples, float(mp.resolution_deg),
                       float(mp.alpha), float(mp.p_max_deg), float(mp.v_max_dps), x, v)


class SimActuator(ActuatorBase):
    """A side's simulated joints: the true plant (1) of each, its environment and its
    measurement; at one joint on floats, for an arm over arrays of its joints."""

    def __init__(self, cfg: Config, role: str):
        # one joint is this configuration itself (as the single-joint side reads it)
        cfgs = [cfg] if cfg.joints == 1 else joint_configs(cfg)
        self.n = len(cfgs)
        self.name = "+".join([f"sim-{role}"] * self.n)
        self.role = role
        self.dt = cfg.runtime.period_s
        self.plant = _plant(cfgs, role, self.n)
        mps = [measure_params(c) for c in cfgs]
        # the structural switches are the shared `measurement` section's; the coefficients
        # may differ by joint (a joint's drive ranges: its can.* entries)
        cols = tuple(np.array([float(getattr(m, f)) for m in mps]) for f in SENSOR_FIELDS)
        self.sim = core.SimJoints(self.plant, (mps[0].quantized, mps[0].fields, mps[0].delay_samples,
                                                  cols), 0.0, 0.0, self.dt, self.n == 1)
        self.t = 0.0
        self.clock_running = False
        self.enabled = False
        self.x1, self.x2 = self.sim.reading()
        self.nan: Any = math.nan if self.n == 1 else np.full(self.n, math.nan)

    def start_experiment(self) -> None:
        self.clock_running = True

    def enable(self) -> None:
        self.enabled = True

    def disable(self) -> None:
        self.enabled = False

    def read(self) -> Feedback:
        return Feedback(self.x1, self.x2, self.nan if self.n == 1 else self.nan.copy(),
                        time.perf_counter_ns(), True)

    def command(self, u: Any) -> None:
        self._hold(u if self.enabled else 0.0, 1)

    def skipped(self, periods: int) -> None:
        # the plant lives in wall time, as a motor does: over the deadlines the loop missed it
        # kept the last command (the crate holds it: None), and the operator's profile went on
        self._hold(None, periods)

    def _hold(self, u: Any, periods: int) -> None:
        # before the experiment starts the profile time stays at 0 but the plant still moves
        running = self.clock_running
        self.x1, self.x2 = self.sim.hold(u, self.t, self.dt, periods, not running)
        if running:
            for _ in range(periods):      # the clock sums its periods, as the crate's does
                self.t += self.dt

    def truth(self) -> dict[str, Any]:
        x, v, f, xh = self.sim.truth(self.t)
        # a slave has no operator target: one NaN, which the log leaves out
        return {"x": x, "v": v, "f_ext": f, "x_h": xh if self.role == "master" else math.nan,
                **({"t": self.t} if self.n == 1 else {})}


def make_sim_actuator(cfg: Config, role: str) -> SimActuator:
    return SimActuator(cfg, role)
