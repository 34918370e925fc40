"""A full teleoperation run over CAN: the pieces `teleop demo --can` and the tests share.

Two simulated drives (``teleop can simulate``, one process each) on python-can
`udp_multicast` buses (one per side, distinct ids), the master's pushed by the operator model, the slave's
against the wall (`deploy/master-can-sim.toml`, `deploy/slave-can-sim.toml`); `teleop slave` and
`teleop master` drive them with ``actuator.kind`` = the protocol and talk over Zenoh on loopback.

Ground truth: each drive records its true state and external force (``--trace``, channel
/drive/truth); the metrics use it in place of the sides' x_true/f_ext_true (nan for a CAN
actuator), interpolated at the sides' tick times (`sim.logs.metrics.with_truth`).

Timing the comparison with the in-process simulator must account for: the Zenoh age of the
remote values (as in `teleop demo`), and the CAN measurement age: the position a side uses at
tick n is the drive's reply to the command of tick n−1, sampled when that command arrived, so it
is about one period minus half a CAN cycle old (`can_measurement_age_s`). The in-process run adds
that age, rounded to samples, to the link delay of both directions (the remote values are that
much older); `sim.batch.experiment` has no own-measurement delay, so a side's own position being that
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
from common.motors import protocols

ROOT = Path(__file__).resolve().parents[2]
ROLE_CONFIGS = {"master": ROOT / "deploy" / "master-can-sim.toml",
                "slave": ROOT / "deploy" / "slave-can-sim.toml"}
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
    protocols.get(protocol)                 # an unknown name lists the valid ones
    port = port + (1 if role == "slave" else 0)
    return [f'can.channel="{group}"', f'can.bus_options=["port={port}"]',
            f'actuator.kind="{protocol}"']


def in_side_bus_sets(role: str, tag: str, protocol: str, answer_in_thread: bool = True) -> list[str]:
    """Overrides putting `role` on a bus of its own whose drive lives in the side's process
    (`sim.drives.side`); `tag` keeps one run's channels apart from another's.
    `answer_in_thread`: a `teleop_sim` bus, each frame answered in the side's own thread as it is
    sent (`sim.drives.teleop_sim`: no drive thread taking the GIL mid-tick); else a python-can
    virtual bus served by a thread of the side's process (an arm's: at 8 joints a side that
    overran on teleop_sim never blocked, and at SCHED_FIFO starved its own Zenoh threads)."""
    from sim.drives.teleop_sim import INTERFACE
    protocols.get(protocol)
    interface = INTERFACE if answer_in_thread else "virtual"
    return [f'can.channel="{role}-{tag}"', f'can.interface="{interface}"',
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
    argv = [sys.executable, "-m", "common.cli.main", "can", "simulate",
            "--config", str(ROLE_CONFIGS[role]),
            "--protocol", protocol, "--trace", str(trace), "--duration-s", f"{duration_s:g}",
            *sum((["--set", s] for s in sets), [])]
    return _wait_ready(argv, duration_s, procs, log, f"{role} drive")


def start_drives(protocol: str, group: str, port: int, overrides: list[str], traces: dict[str, Path],
                 duration_s: float, procs: list[subprocess.Popen], log: Path,
                 configs: dict[str, Any] | None = None,
                 role_sets: dict[str, list[str]] | None = None) -> subprocess.Popen:
    """Both simulated drives of a pair in one process (`python -m sim.drives.pair`, a `DriveHost`),
    listening when this returns. `configs`: a role's drive file in place of ROLE_CONFIGS';
    `role_sets`: overrides of one drive only."""
    argv = [sys.executable, "-m", "sim.drives.pair", "--protocol", protocol, "--group", group,
            "--port", str(port), "--duration-s", f"{duration_s:g}",
            *sum((["--trace", f"{r}={t}"] for r, t in traces.items()), []),
            *sum((["--config", f"{r}={f}"] for r, f in (configs or {}).items()), []),
            *sum((["--role-set", f"{r}={x}"] for r, xs in (role_sets or {}).items() for x in xs), []),
            *sum((["--set", s] for s in overrides), [])]
    return _wait_ready(argv, duration_s, procs, log, "drives")


def _wait_ready(argv: list[str], duration_s: float, procs: list[subprocess.Popen], log: Path,
                what: str) -> subprocess.Popen:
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
    raise TeleopError(f"the simulated {what} did not start within {READY_TIMEOUT_S} s: "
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
    # both on CLOCK_MONOTONIC (one host), whichever clock each log's times are on
    t_op0_ns = master_truth.monotonic_ns(int(tr["log_time_ns"][i])) - tr["t_op_s"][i] * 1e9
    return float((master_log.monotonic_ns(ramp[0]) - t_op0_ns) * 1e-9)


def main(argv: list[str] | None = None) -> int:
    """Both simulated drives of a pair, one process, one thread (`sim.drives.host.DriveHost`)."""
    import argparse

    from common.config import load_config
    from sim.drives.cli import serve, stop_on_signals
    from sim.drives.host import DriveHost, make_sim_can_motor

    p = argparse.ArgumentParser(prog="python -m sim.drives.pair", description=main.__doc__)
    p.add_argument("--protocol", choices=protocols.names(), default=protocols.DEFAULT)
    p.add_argument("--group", required=True, help="multicast group of both buses")
    p.add_argument("--port", type=int, required=True, help="the master's bus; the slave's is +1")
    p.add_argument("--trace", action="append", default=[], metavar="ROLE=FILE.mcap",
                   help="record that drive's true state (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override for both drives, repeatable")
    p.add_argument("--config", action="append", default=[], metavar="ROLE=FILE.toml",
                   help="that drive's config file in place of deploy/ROLE-can-sim.toml")
    p.add_argument("--role-set", action="append", default=[], metavar="ROLE=KEY=VALUE",
                   help="config override for that drive only, after --set")
    p.add_argument("--duration-s", type=float, default=30.0, help="end by itself after this")
    args = p.parse_args(argv)
    stopping = stop_on_signals()
    try:
        traces = dict(t.split("=", 1) for t in args.trace)
        files = {**ROLE_CONFIGS, **dict(c.split("=", 1) for c in args.config)}
        own: dict[str, list[str]] = {"master": [], "slave": []}
        for item in args.role_set:
            role, _, kv = item.partition("=")
            if role not in own:
                raise TeleopError(f"--role-set {item!r}: not master=KEY=VALUE or slave=KEY=VALUE")
            own[role].append(kv)
        motors = []
        for role in ("master", "slave"):
            cfg = load_config(files[role], bus_sets(role, args.group, args.port,
                                                    args.protocol) + args.set + own[role])
            m = make_sim_can_motor(args.protocol, cfg)
            if traces.get(role):
                m.trace(traces[role])
            motors.append(m)
        host = DriveHost(motors).start()
    except (TeleopError, ValueError) as err:
        print(f"sim.drives.pair: error: {err}", file=sys.stderr)
        return 2
    try:
        serve(stopping, args.duration_s)
    finally:
        host.stop()
    for role, m in zip(("master", "slave"), motors):
        print(f"{role} done received={m.received} replies={m.replies}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
