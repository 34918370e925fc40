"""The control core's simulated plants and batch loop, as the rest of the project reaches them
(the crate's `plant.rs`, `batch.rs`; only `common/control/` imports the binding).

- `Plant(lanes, masters, joint, profile, script, operator, wall, method, substeps)`: true
  joints (1) with their environments, lanes [0, masters) pushed by the operator model (43), the
  others by a wall each; `.step(x, v, u, t0, dt)` integrates one period with the command held,
  `.force(x, v, t)` gives the true external forces and the operator's x_h; `.step1` and
  `.force1` the same for a one-lane plant on floats (a process's joint).
- `arm_step(plant, x, v, u, t0, dt, dynamics)`: a coupled arm's joints, the lanes of a `Plant`,
  over one period with the command held, the accelerations from `dynamics(x, v, tau)` (the
  arm's rigid body, Pinocchio's: `sim.batch.coupled_arm`).
- `Batch(groups, plant, sensor, dt, n_steps, new_m2s, m2s_of, new_s2m, s2m_of, ring,
  oracle_force, fwd_delay, hp, record)`: B runs of both sides through the side step
  (`side.rs`), the link from the given tables; `.run(steps)` without the GIL, `.totals()`,
  `.traces()`.
- `Metrics(runs, hp)`: the metrics' running sums for a loop that is not a `Batch`.
- `Sensor(quantized, fields, delay_samples, resolution_deg, alpha, p_max_deg, v_max_dps, x, v)`:
  one joint's simulated sensor with its state; `.measure(x, v, dt)` its next reading.
- `SimJoints(plant, sensor, x, v, dt)`: a process's simulated joints, the lanes of `plant` with
  their true state and sensor (`sensor` as `Batch`'s, over the lanes); `.hold(u, t0, dt,
  periods, held)` steps and measures every joint over the periods (u None: the last command)
  and gives the reading as a (2, joints) array, `.truth(t)` (x, v, f_ext, x_h) as (4, joints).
- `DriveRotor(joint, wall, operator, method, substeps, step_s, scale, encoder, t_last)`: a
  simulated CAN drive's joint, its environment, torque scale and encoder (`can_drive.rs`),
  which `sim.drives.host` builds from a drive's config.
"""

from __future__ import annotations

from common import _core

Batch = _core.Batch
Plant = _core.Plant
Metrics = _core.Metrics
Sensor = _core.Sensor
SimJoints = _core.SimJoints
arm_step = _core.arm_step
DriveRotor = _core.DriveRotor
TRACE_SIGNALS: tuple[str, ...] = tuple(_core.TRACE_SIGNALS)
METRIC_TOTALS: tuple[str, ...] = tuple(_core.METRIC_TOTALS)
