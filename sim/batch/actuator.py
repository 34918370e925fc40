"""The simulated plant behind the actuator interface, for the master and slave processes.

Each tick the process reads the measured state and commands a force; the command is held over one
period and the true plant (sim/batch/models.py) is integrated over it, so a real-time run advances the
plant exactly like the in-process simulator. When the loop misses deadlines (`skipped`) the
plant goes on over them under the last command, as a real motor would: the two processes'
plants stay on one wall-clock time axis whatever each loop misses. The master's plant is pushed
by the operator model,
the slave's by the wall. The experiment clock (the operator's profile) starts at
`start_experiment()`; before it, the plant still integrates but the profile stays at t = 0.
"""

from __future__ import annotations

import math
import time

from common.actuator import ActuatorBase, Feedback
from common.config import Config

from sim.batch.models import (integrate, measure, measure_init, measure_params, operator_force,
                     operator_params, operator_target, plant_params, wall_force, wall_params)


class SimActuator(ActuatorBase):
    """A simulated joint: the true plant (1), its environment and its measurement."""

    def __init__(self, cfg: Config, role: str):
        self.name = f"sim-{role}"
        self.role = role
        self.pp = plant_params(cfg)
        self.op = operator_params(cfg)
        self.wp = wall_params(cfg)
        self.mp = measure_params(cfg)
        self.dt = cfg.runtime.period_s
        self.substeps = cfg.sim.substeps
        self.method = cfg.sim.integrator
        self.x = 0.0
        self.v = 0.0
        self.t = 0.0
        self.clock_running = False
        self.enabled = False
        self.u = 0.0
        self.ms = measure_init(self.mp, self.x, self.v)
        self.ms, self.x1, self.x2 = measure(self.mp, self.ms, self.x, self.v, self.dt)
        # the operator's target by time: RK4 asks for each sub-step's midpoint twice and for
        # the end of one sub-step as the start of the next, and `truth` for the period's end
        # (at eight joints the profile's evaluations were a third of the plant's cost)
        self._targets: dict[float, tuple] = {}
        self._force = self._operator_force if role == "master" else self._wall_force
        self._force_held = lambda x, v, t: self._force(x, v, 0.0)
        self._fast = _fast_rk4_applies(self.pp, self.method)

    def _target(self, t: float) -> tuple:
        hit = self._targets.get(t)
        if hit is None:
            if len(self._targets) >= 8:       # one period's times, and the last one's end
                self._targets.clear()
            hit = self._targets[t] = operator_target(self.op, t)
        return hit

    def _operator_force(self, x: float, v: float, t: float) -> float:
        return operator_force(self.op, x, v, t, self._target(t))

    def _wall_force(self, x: float, v: float, t: float) -> float:
        return wall_force(self.wp, x, v)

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
            t0 = self.t
            dt = self.dt if self.clock_running else 0.0
            # before the experiment starts the profile time stays at 0 but the plant still moves
            force = self._force if self.clock_running else self._force_held
            if self._fast:
                self.x, self.v = self._rk4(float(self.u), t0 if self.clock_running else None)
            else:
                self.x, self.v = integrate(self.pp, self.x, self.v, float(self.u), force, t0,
                                           self.dt, self.substeps, self.method)
            self.t = t0 + dt
            self.ms, self.x1, self.x2 = measure(self.mp, self.ms, self.x, self.v, self.dt)

    def _rk4(self, u: float, t0: float | None) -> tuple[float, float]:
        """`integrate`'s RK4 over one period on this joint's floats, with the plant's
        acceleration written inline and the operator's target asked once per time: the same
        operations in the same order, so the same bits (tests/test_lighter_side.py), for about
        a third of the calls (at eight joints the plants' calls were a quarter of a tick).
        `t0` None: before the experiment, the profile held at t = 0. Only where
        `_fast_rk4_applies`."""
        pp = self.pp
        k, b, load, m = pp.force_coeff, pp.damping, pp.load, pp.mass
        h = self.dt / self.substeps
        x, v = self.x, self.v
        master = self.role == "master"
        op, wp = self.op, self.wp
        if master:
            def force(xx: float, vv: float, target: tuple) -> float:
                return operator_force(op, xx, vv, 0.0, target)
        else:
            def force(xx: float, vv: float, target: tuple) -> float:
                return wall_force(wp, xx, vv)
        t = t0
        start = mid = end = None
        for _ in range(self.substeps):
            if master:
                if t is None:
                    start = mid = end = self._target(0.0)
                else:
                    # the period's start is the last one's truth (cached); the rest once each
                    start = self._target(t) if t == t0 else end
                    mid = operator_target(self.op, t + 0.5 * h)
                    end = operator_target(self.op, t + h)
            q1 = (k * u + force(x, v, start) - b * v + load) / m
            xb, vb = x + 0.5 * h * v, v + 0.5 * h * q1
            q2 = (k * u + force(xb, vb, mid) - b * vb + load) / m
            xc, vc = x + 0.5 * h * vb, v + 0.5 * h * q2
            q3 = (k * u + force(xc, vc, mid) - b * vc + load) / m
            xd, vd = x + h * vc, v + h * q3
            q4 = (k * u + force(xd, vd, end) - b * vd + load) / m
            x = x + (h / 6.0) * (v + 2.0 * vb + 2.0 * vc + vd)
            v = v + (h / 6.0) * (q1 + 2.0 * q2 + 2.0 * q3 + q4)
            if t is not None:
                t += h
        return x, v

    def truth(self) -> dict[str, float]:
        t = self.t
        xh = self._target(t)[1] if self.role == "master" else math.nan
        return {"x": self.x, "v": self.v, "f_ext": float(self._force(self.x, self.v, t)),
                "x_h": float(xh), "t": t}


def _fast_rk4_applies(pp, method: str) -> bool:
    """Whether `SimActuator._rk4` is `integrate` for this plant: RK4 on floats, with neither
    Coulomb friction nor cogging (the two terms it does not write out)."""
    return (method == "rk4"
            and all(type(getattr(pp, f)) is float for f in ("mass", "damping", "force_coeff", "load"))
            and not pp.coulomb and not pp.cogging)


def make_sim_actuator(cfg: Config, role: str) -> SimActuator:
    return SimActuator(cfg, role)
