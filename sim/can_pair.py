"""A full teleoperation run over CAN: the pieces `teleop demo --can` and the tests share.

Two simulated drives (``python -m sim.can_motor``, one process each) on python-can
`udp_multicast` buses (one per side, distinct ids), the master's pushed by the operator model, the slave's
against the wall (`deploy/master-can-sim.toml`, `deploy/slave-can-sim.toml`); `teleop slave` and
`teleop master` drive them with ``actuator.kind`` = mit or odrive and talk over Zenoh on loopback.

Ground truth: each drive records its true state and external force (``--trace``, channel
/drive/truth); the metrics use it in place of the sides' x_true/f_ext_true (nan for a CAN
actuator), interpolated at the sides' tick times (`sim.logmetrics.with_truth`).

Timing the comparison with the in-process simulator must account for: the Zenoh age of the
remote values (as in `teleop demo`), and the CAN measurement age: the position a side uses at
tick n is the drive's reply to the command of tick n−1, sampled when that command arrived, so it
is about one period minus half a CAN cycle old (`can_measurement_age_s`). The in-process run adds
that age, rounded to samples, to the link delay of both directions (the remote values are that
much older); `sim.experiment` has no own-measurement delay, so a side's own position being that
old is not modelled.

The operator's clock starts at the master drive's enable, just before the master starts to wait
for the slave; `operator_clock_lead_s` is how far it runs ahead of the runtime's experiment
clock (it only shifts the run while it is below Table I's 4 s at rest).
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from common.errors import TeleopError

ROOT = Path(__file__).resolve().parents[1]
ROLE_CONFIGS = {"master": ROOT / "deploy" / "master-can-sim.toml",
                "slave": ROOT / "deploy" / "slave-can-sim.toml"}
PROTOCOLS = ("odrive", "mit")
READY_TIMEOUT_S = 20.0          # a drive process prints "ready" when it listens
KILL_GRACE_S = 10.0             # `timeout -s KILL` margin beyond a process's own bound
DRIVE_DRAIN_S = 1.0             # after the sides end, let the drives work off frames in flight


def unique_bus() -> tuple[str, int]:
    """A multicast group and port of its own (one per run, so parallel runs do not mix)."""
    return f"239.74.{random.randint(100, 250)}.{random.randint(1, 250)}", random.randrange(40000, 59998, 2)


def bus_sets(role: str, group: str, port: int, protocol: str) -> list[str]:
    """Overrides putting `role` on the pair's bus: the master on `port`, the slave on `port`+1
    (one bus each, as on two hosts; a shared bus works too but doubles every process's load:
    udp_multicast hands every frame to every socket in the group)."""
    if protocol not in PROTOCOLS:
        raise TeleopError(f"CAN protocol {protocol!r} is not one of {', '.join(PROTOCOLS)}")
    port = port + (1 if role == "slave" else 0)
    return [f'can.channel="{group}"', f'can.bus_options=["port={port}"]',
            f'actuator.kind="{protocol}"']


def spawn(argv: list[str], bound_s: float, procs: list[subprocess.Popen], **kw: Any
          ) -> subprocess.Popen:
    """Start `argv` under `timeout -s KILL` in its own process group; registered in `procs`."""
    p = subprocess.Popen(["timeout", "-s", "KILL", f"{bound_s + KILL_GRACE_S:.0f}", *argv],
                         cwd=ROOT, start_new_session=True, stdin=subprocess.DEVNULL,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)), **kw)
    procs.append(p)
    return p


def start_drive(role: str, protocol: str, sets: list[str], trace: Path, duration_s: float,
                procs: list[subprocess.Popen], log: Path) -> subprocess.Popen:
    """The simulated drive of `role`, listening when this returns."""
    argv = [sys.executable, "-m", "sim.can_motor", "--config", str(ROLE_CONFIGS[role]),
            "--protocol", protocol, "--trace", str(trace), "--duration-s", f"{duration_s:g}",
            *sum((["--set", s] for s in sets), [])]
    err = open(log, "w")
    p = spawn(argv, duration_s, procs, stdout=subprocess.PIPE, stderr=err, text=True)
    err.close()
    end = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < end:
        line = p.stdout.readline()
        if "ready" in line:
            return p
        if not line and p.poll() is not None:
            break
    stop_process(p)
    raise TeleopError(f"the simulated {role} drive did not start within {READY_TIMEOUT_S} s: "
                      + " | ".join(log.read_text().strip().splitlines()[-3:]))


def stop_process(p: subprocess.Popen, grace_s: float = 5.0) -> None:
    """SIGTERM the process group, then SIGKILL it after `grace_s`."""
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            p.wait(grace_s)
        except subprocess.TimeoutExpired:
            kill_group(p)
    if p.stdout:
        p.stdout.close()


def kill_group(p: subprocess.Popen) -> None:
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    try:
        p.wait(5)
    except subprocess.TimeoutExpired:
        pass


def can_measurement_age_s(cycle_p50_us: float, dt: float) -> float:
    """How old the position a side uses is: one period minus the command's half of a cycle."""
    return dt - 0.5 * cycle_p50_us * 1e-6


def operator_clock_lead_s(master_log: Any, master_truth: Any) -> float:
    """Seconds the master drive's operator clock runs ahead of the runtime's experiment clock."""
    import numpy as np
    tr = master_truth.arrays("/drive/truth")
    ev = master_log.messages.get("/master/events", [])
    ramp = [t for t, m in ev if m.get("kind") == "ramp"]
    on = np.flatnonzero(tr["enabled"] > 0) if tr else []
    if not ramp or not len(on):
        return float("nan")
    i = on[0]
    t_op0_ns = tr["log_time_ns"][i] - tr["t_op_s"][i] * 1e9
    return float((ramp[0] - t_op0_ns) * 1e-9)
