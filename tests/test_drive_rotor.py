"""A simulated CAN drive's rotor (common/core/src/can_drive.rs, `sim.drives.host.drive_rotor`)
against the paper's plant integrated in Python (`sim.batch.models.integrate`, what the arm
studies integrate): the same joint, wall and operator, stepped over the same times."""

from __future__ import annotations

import math

import pytest

from common.config import load_config
from common.motors.driver import to_controller, to_drive
from sim.batch.models import (integrate, operator_force, operator_params, wall_force,
                              wall_params)
from sim.drives.host import drive_rotor, sim_plant

pytestmark = pytest.mark.pure

# the two sum the same terms in another order (and the crate multiplies by 1/M where Python
# divides by M): over a few thousand steps they part by rounding only, far below this
TOL_DEG = 1e-8


def reference(cfg, rotor_times, torque_nm, op_t0: float | None):
    """(x, v) after integrating the config's drive plant in Python from rest over `rotor_times`
    (the host's clock at each frame), the torque held, as a drive would between frames."""
    pl, c = sim_plant(cfg), cfg.can
    wall = wall_params(cfg) if c.sim.wall else None
    op = operator_params(cfg) if c.sim.operator else None

    def force(x, v, t):
        f = wall_force(wall, x, v) if wall is not None else 0.0
        if op is not None:
            f += operator_force(op, x, v, 0.0 if op_t0 is None else t - op_t0)
        return f

    u = to_controller(c, 0.0, 0.0, torque_nm)[2]
    x = v = sim_t = 0.0
    last = rotor_times[0]
    for now in rotor_times[1:]:
        total = min(now - last, 0.05)
        last = now
        n = max(1, math.ceil(total / cfg.sim.dt_s))
        h = total / n
        for _ in range(n):
            x, v = integrate(pl, x, v, u, force, sim_t, h, cfg.sim.substeps, cfg.sim.integrator)
            sim_t += h
    return x, v, sim_t


@pytest.mark.parametrize("sets", [
    ["can.sim.wall=true", "env.wall_position=0.5"],
    ["can.sim.operator=true", "operator.kind=constant", "operator.target_deg=3.0",
     "operator.start_s=0.2", "operator.stop_s=9.0"],
    ["can.sim.wall=true", "can.sim.operator=true", "env.wall_position=1.0", "sim.integrator=euler",
     "sim.substeps=3", "plant.coulomb=0.05"],
])
def test_the_rotor_moves_as_the_plant_integrated_in_python(sets):
    cfg = load_config(overrides=["can.torque_nm_per_unit=0.1", "can.direction=-1", *sets])
    law = (0.0, 0.0, 0.0, 0.0, -0.3, 2.0, 0.0)      # a constant -0.3 N·m: +3 force units
    rotor = drive_rotor(cfg)
    t0 = rotor.t_last
    rotor.start()                                   # the operator's clock from here
    # frames 0.7-1.3 ms apart, and one stall longer than a drive integrates at once (50 ms)
    times = [t0]
    for n in range(1500):
        times.append(times[-1] + (0.0007 if n % 2 else 0.0013) + (0.2 if n == 700 else 0.0))
    for now in times[1:]:
        rotor.advance(now, law)
    x, v, sim_t = reference(cfg, times, -0.3, 0.0)
    assert rotor.sim_t == pytest.approx(sim_t, abs=1e-9)
    assert rotor.x == pytest.approx(x, abs=TOL_DEG) and rotor.v == pytest.approx(v, abs=1e-6)
    assert abs(rotor.x) > 0.1                       # it moved: the comparison means something


def test_the_law_reads_the_encoder_and_clamps():
    # MIT's τ = kp (p − (p_meas − p_zero)) + kd (v − v_meas) + t within ±T_MAX, at the reading
    cfg = load_config(overrides=["can.zero_offset_deg=2.0"])
    rotor = drive_rotor(cfg)
    rotor.x, rotor.v = 10.0, -4.0
    p, v = rotor.drive_state()
    assert (p, v) == pytest.approx(to_drive(cfg.can, 10.0, -4.0, 0.0)[:2])
    law = (0.5, 0.1, 3.0, 0.2, 0.05, 10.0, 0.01)
    want = 3.0 * (0.5 - (p - 0.01)) + 0.2 * (0.1 - v) + 0.05
    assert rotor.tau_nm(law) == pytest.approx(want)
    assert rotor.tau_nm((0.5, 0.1, 3.0, 0.2, 0.05, 0.1, 0.01)) == pytest.approx(math.copysign(0.1, want))
    assert rotor.tau_nm(None) == 0.0
