"""`teleop demo`: master and slave as two OS processes over Zenoh on loopback, then a summary.

The master listens on a free loopback port and the slave connects (either may start first). Both run the paper's experiment in real time on simulated
plants and log to MCAP. Afterwards the spec's metrics are computed from the two logs and printed
beside those of the in-process simulator with the same settings and the one-way delay the link
actually measured, rounded to whole samples.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from common.cli.helpers import Progress, add_config_arguments, print_json, resolve_config, table
from common.control.coupling import resolve_mode
from common.config import Config, with_overrides
from common.errors import ConfigError, TeleopError
from common.motors import protocols
from transport.ports import free_port


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, metavar="S", help="experiment time (default "
                   "runtime.duration_s, 20 s: the paper's experiment)")
    add_config_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--joints", type=int, metavar="N", help="each side an arm of N independent "
                   "joints, the reference arm (sim/batch/arm.py: Table I scaled and delayed per "
                   "joint, a wall per joint); metrics per joint (default: the config's joints); "
                   "with --can: MIT drives on one CAN FD bus a side, --can-drives in-side")
    p.add_argument("--out", metavar="DIR", default="out/demo", help="logs and plots (default out/demo)")
    p.add_argument("--can", choices=protocols.names(), help="each side drives a simulated CAN motor "
                   "of this protocol (configs deploy/master-can-sim.toml, "
                   "deploy/slave-can-sim.toml; --config is ignored)")
    p.add_argument("--can-drives", choices=CAN_DRIVES, default="in-side",
                   help="with --can: each drive in its side's process, answering each frame "
                   "as the side sends it (in-side, the default: two processes in all; an arm's "
                   "on a python-can virtual bus, the only layout for an arm), both drives in one process serving both buses over udp_multicast "
                   "(shared), or one process each (separate)")
    p.add_argument("--live", metavar="[HOST:]PORT", help="serve both sides' channels live to "
                   "Foxglove on one WebSocket (loopback unless HOST is given; the sides forward "
                   "to this process: docs/foxglove.md)")


def teleop_argv() -> list[str]:
    exe = Path(sys.executable).with_name("teleop")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "common.cli.main"]


def _stop(proc: subprocess.Popen, grace_s: float = 3.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def pair_env(cfg: Config) -> dict[str, str]:
    """The environment of the two sides: a fresh link key for this run (neither a file nor any
    set-up needed), unless link.key_file or $TELEOP_LINK_KEY names one."""
    from transport.auth import KEY_ENV, new_key_text
    env = dict(os.environ)
    if not cfg.link.key_file and not env.get(KEY_ENV):
        env[KEY_ENV] = new_key_text().strip()
    return env


def run_pair(cfg, overrides: list[str], config_file: str | list[str] | None, out: Path, progress: Progress | None,
             role_args: dict[str, list[str]] | None = None, order: tuple[str, ...] = ("master", "slave"),
             procs_out: list | None = None, launcher: list[str] | None = None) -> dict:
    """Start slave and master, wait for both, return their summaries and log paths.

    `role_args`: extra arguments per role (e.g. its own --config); `order`: which starts first;
    `procs_out`: every process started is also appended there (for a caller's clean-up);
    `launcher`: the command a side runs as in place of `teleop` (it takes teleop's arguments).

    The master listens on a port that was free when chosen; another process can take it before
    the master binds it. Then the pair is started again on a new port, up to `PORT_TRIES` times."""
    args = (cfg, overrides, config_file, out, progress, role_args, order, procs_out, launcher)
    for _ in range(PORT_TRIES - 1):
        try:
            return _run_pair_once(*args, free_port())
        except PortTaken:
            pass
    return _run_pair_once(*args, free_port())


PORT_TRIES = 3


class PortTaken(TeleopError):
    """The master's listening port was taken between choosing it and binding it."""


def _run_pair_once(cfg, overrides: list[str], config_file: str | list[str] | None, out: Path,
                   progress: Progress | None, role_args: dict[str, list[str]] | None,
                   order: tuple[str, ...], procs_out: list | None, launcher: list[str] | None,
                   port: int) -> dict:
    files = [config_file] if isinstance(config_file, str) else list(config_file or [])
    common = [*sum((["--config", f] for f in files), []), *sum((["--set", o] for o in overrides), [])]
    role_args = role_args or {}
    logs = {r: out / f"{r}.mcap" for r in ("master", "slave")}
    sums = {r: out / f"{r}-summary.json" for r in ("master", "slave")}
    errs = {r: out / f"{r}.stderr.txt" for r in ("master", "slave")}
    endpoint = f'"tcp/127.0.0.1:{port}"'
    role_sets = {"master": ["--set", f"zenoh.listen=[{endpoint}]"],
                 "slave": ["--set", f"zenoh.connect=[{endpoint}]"]}
    procs: dict[str, subprocess.Popen] = {}
    files = {}
    env = pair_env(cfg)
    cpu = CpuWindow(cfg.runtime.duration_s)
    # a hang guard, not a deadline: each side gives up on its own after wait_for_peer_s, so the
    # pair is given that on top of its run (a loaded host starts a process in seconds)
    budget = (cfg.runtime.duration_s + cfg.runtime.linger_s + cfg.runtime.wait_for_peer_s
              + 15.0)
    t0 = time.monotonic()
    failed = None
    try:
        for role in order:
            files[role] = open(errs[role], "w")
            procs[role] = subprocess.Popen(
                [*(launcher or teleop_argv()), role, *role_args.get(role, []), *common, *role_sets[role],
                 "--log", str(logs[role]), "--summary", str(sums[role])],
                stdout=files[role], stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
            if procs_out is not None:
                procs_out.append(procs[role])
        while any(p.poll() is None for p in procs.values()):
            # a side that failed ends the pair now: the other would wait for it until the budget
            failed = next((r for r, p in procs.items() if p.returncode not in (None, 0)), None)
            if failed:
                break
            el = time.monotonic() - t0
            if progress:
                progress(min(el, cfg.runtime.duration_s), cfg.runtime.duration_s)
            cpu.sample(el, procs)
            if el > budget:
                raise TeleopError(f"demo: the processes did not finish within {budget:.0f} s; "
                                  f"see {errs['master']} and {errs['slave']}")
            time.sleep(0.2)
    finally:
        for p in procs.values():
            _stop(p)
        for f in files.values():
            f.close()
    for role in ([failed] if failed else []) + list(procs):
        p = procs[role]
        if p.returncode != 0:
            tail = errs[role].read_text().strip().splitlines()[-3:]
            msg = f"demo: the {role} process failed (exit {p.returncode}): " + " | ".join(tail)
            if role == "master" and "Address already in use" in msg:
                raise PortTaken(msg)
            raise TeleopError(msg)
    return {"logs": logs, "summaries": {r: json.loads(sums[r].read_text()) for r in sums},
            "stderr": errs, "cpu": cpu.result()}


class CpuWindow:
    """Each side process's CPU in steady state: its threads' /proc CPU time at two moments well
    inside the experiment (after start-up and the ramp, before the stop), as fractions of one
    core, in total and per thread name."""

    def __init__(self, duration_s: float):
        # the processes start their loops within about 2 s; the experiment ends at duration_s
        self.at = (2.0 + 0.2 * duration_s, 1.0 + 0.9 * duration_s)
        self.readings: list[tuple[float, dict]] = []

    def sample(self, elapsed_s: float, procs: dict[str, subprocess.Popen]) -> None:
        if len(self.readings) >= 2 or elapsed_s < self.at[len(self.readings)]:
            return
        from common.runtime.cpu import thread_cpu_s
        self.readings.append((time.monotonic(), {r: thread_cpu_s(p.pid) for r, p in procs.items()
                                                 if p.poll() is None}))

    def result(self) -> dict:
        from common.runtime.cpu import by_name
        out: dict = {"window_s": [round(a, 2) for a in self.at], "threads": {}}
        if len(self.readings) < 2:
            return out
        (t0, a), (t1, b) = self.readings
        for role in ("master", "slave"):
            if a.get(role) and b.get(role):
                th = by_name(a[role], b[role], t1 - t0)
                out[role] = round(sum(th.values()), 4)
                out["threads"][role] = {k: round(v, 4) for k, v in th.items() if v >= 0.0005}
        return out


def run_can_pair(protocol: str, overrides: list[str], out: Path, progress: Progress | None,
                 procs: list | None = None, drives: str = "in-side",
                 role_files: dict[str, list[str]] | None = None,
                 role_configs: dict[str, Any] | None = None,
                 drive_sets: dict[str, list[str]] | None = None, arm: int = 1,
                 side_args: list[str] | None = None) -> tuple[Config, dict]:
    """Both simulated drives, then slave and master driving them; the pair plus the drives' traces.
    `drives`: "shared" (both in one process, over udp_multicast), "separate" (a process each) or
    "in-side" (each in its side's process, `sim.drives.side`: one joint's on a `teleop_sim` bus,
    answered in the side's thread, an arm's on a python-can virtual bus);
    `role_files`: more --config files of one side, after its simulated-drive file (e.g. the
    [identified] fragment of its own motor); `role_configs`: a side's file in place of
    deploy/ROLE-can-sim.toml, for its side and its drive; `drive_sets`: overrides of one drive
    only (shared and in-side drives). `overrides` must leave the bus (interface, channel) alone.
    `arm`: each side the reference arm of this many MIT joints on one CAN FD bus, its drives in
    its process (in-side; the drives keep no truth trace: the metrics use the measured states).
    `side_args`: more arguments of both sides (e.g. `--live-forward`).

    The slave starts first, so the master (whose drive's enable starts the operator's clock)
    hears it soon after it enables."""
    from common.config import load_config
    from sim.drives.pair import DRIVE_DRAIN_S, ROLE_CONFIGS, bus_sets, start_drive, start_drives, \
        stop_process, unique_bus, in_side_bus_sets

    procs = procs if procs is not None else []
    files = {**ROLE_CONFIGS, **(role_configs or {})}
    if drives not in CAN_DRIVES:
        raise TeleopError(f"simulated drives {drives!r}: not one of {', '.join(CAN_DRIVES)}")
    group, port = unique_bus()
    arms = [s.name for s in protocols.every() if s.arm is not None]
    if arm > 1 and (protocol not in arms or drives != "in-side"):
        raise ConfigError(f"an arm of {arm} joints over CAN: drives whose protocol runs an arm "
                          f"(--can {'|'.join(arms)}), each side's in its process (--can-drives "
                          f"in-side); got --can {protocol}, --can-drives {drives}")
    if drives == "in-side":
        role_bus = {r: in_side_bus_sets(r, group, protocol, answer_in_thread=arm == 1)
                    for r in ("master", "slave")}
        if arm > 1:
            from sim.batch.arm import can_arm_overrides
            key = protocols.get(protocol).id_key
            for r in role_bus:
                first = getattr(load_config(files[r], role_bus[r]).can, key)
                role_bus[r] += can_arm_overrides(arm, key, first)
    else:
        role_bus = {r: bus_sets(r, group, port, protocol) for r in ("master", "slave")}
    sets = {r: role_bus[r] + list(overrides) for r in ("master", "slave")}
    cfg = load_config(files["master"], sets["master"])
    bound = cfg.runtime.duration_s + cfg.runtime.wait_for_peer_s + 30.0
    traces = {r: out / f"{r}-drive.mcap" for r in ("master", "slave")}
    more = role_files or {}
    role_args = {r: ["--config", str(files[r]),
                     *sum((["--config", str(f)] for f in more.get(r, [])), []),
                     *sum((["--set", x] for x in role_bus[r]), []), *(side_args or [])]
                 for r in ("master", "slave")}
    launcher = None
    if drives == "in-side":
        launcher = [sys.executable, "-m", "sim.drives.side"]
        for r in role_args:
            if arm == 1:
                role_args[r] += ["--drive-trace", str(traces[r])]
            role_args[r] += sum((["--drive-set", x] for x in (drive_sets or {}).get(r, [])), [])
    started = []
    try:
        if drives == "shared":
            started.append(start_drives(protocol, group, port, list(overrides), traces, bound,
                                        procs, out / "drives.stderr.txt", role_configs, drive_sets))
        elif drives == "separate":
            for role in ("slave", "master"):
                started.append(start_drive(role, protocol, sets[role], traces[role], bound, procs,
                                           out / f"{role}-drive.stderr.txt"))
        pair = run_pair(cfg, list(overrides), None, out, progress, role_args=role_args,
                        order=("slave", "master"), procs_out=procs, launcher=launcher)
    finally:
        if started:
            time.sleep(DRIVE_DRAIN_S)       # the disable frames are in flight: let them land
        for d in started:
            stop_process(d)
    if arm == 1:            # an arm's drives keep no truth trace: its metrics use measured states
        pair["truth"] = {r: str(p) for r, p in traces.items()}
    channel = ({r: load_config(files[r], sets[r]).can.channel for r in sets}
               if drives == "in-side" else group)
    pair["bus"] = {"interface": cfg.can.interface, "channel": channel,
                   "port": None if drives == "in-side" else port}
    return cfg, pair


CAN_DRIVES = ("shared", "separate", "in-side")


def _can_info(cfg: Config, pair: dict) -> dict:
    from common.log.mcaplog import read_log
    from sim.drives.pair import can_measurement_age_s, operator_clock_lead_s
    dt = cfg.runtime.period_s
    act = {r: s.get("actuator", {}) for r, s in pair["summaries"].items()}
    cyc = {r: a.get("cycle_us", {}) for r, a in act.items()}
    ages = {r: can_measurement_age_s(c["p50_us"], dt) if c.get("n") else dt for r, c in cyc.items()}
    lead = operator_clock_lead_s(read_log(pair["logs"]["master"]), read_log(pair["truth"]["master"]))
    return {"protocol": cfg.actuator.kind, "bus": pair["bus"], "cycle_us": cyc,
            "counters": {r: {k: a.get(k) for k in ("sent", "replies", "missed", "bus_errors",
                                                   "clamped", "foreign", "fault")}
                         for r, a in act.items()},
            "measurement_age_ms": {r: a * 1e3 for r, a in ages.items()},
            "measurement_age_samples": {r: max(0, int(round(a / dt))) for r, a in ages.items()},
            "operator_clock_lead_s": lead, "truth": pair["truth"]}


def summarize(cfg: Config, pair: dict, out: Path, can: str | None = None) -> dict:
    """The pair's metrics beside the in-process simulator's at the measured delay (JSON-able)."""
    from sim.logs.metrics import load_pair, logs_metrics
    from sim.logs.plots import plot_run

    how = f"over CAN ({can}, {pair['bus']['interface']}) and Zenoh" if can else "over Zenoh"
    dt = cfg.runtime.period_s
    logs = load_pair([str(p) for p in pair["logs"].values()])
    pm = logs_metrics(logs, dt, cfg.runtime.duration_s, truth=pair.get("truth"))
    two = pm["metrics"]
    delays = two.pop("one_way_delay_ms")
    samples = delay_samples(delays, dt)
    can_info = _can_info(cfg, pair) if can else None
    jobs: dict[str, tuple] = {"in_process": (_in_process_metrics, cfg, samples)}
    can_age_samples = None
    if can_info:
        # The reference is the simulated-plant run: the in-process simulator at the Zenoh delay,
        # which the two-process simulated-plant pair matches (teleop demo). Beside it, the same
        # with the CAN measurement age added to both directions (a side's position is the
        # drive's reply to the previous command): an upper bound, not a model; the pair came out
        # at 0.5-0.9 of it in the runs where nothing stalled.
        extra = can_info["measurement_age_samples"]
        can_age_samples = {"m2s": samples["m2s"] + extra["master"],
                           "s2m": samples["s2m"] + extra["slave"]}
        jobs["with_can_age"] = (_in_process_metrics, cfg, can_age_samples)
    else:
        jobs["replay"] = (_replay, {"logs": pair["logs"]})
    jobs["at_link"] = _measured_link_job(cfg, samples, logs)
    with side_by_side(jobs) as done:        # the plot meanwhile, here
        plot = plot_run(pm["traces"], out / "demo.png",
                        f"two processes {how}: {cfg.estimator.kind.upper()}, "
                        f"delay mode {resolve_mode(cfg, networked=True)}")
    inproc, inproc_can_age = done["in_process"], done.get("with_can_age")
    loops = {}
    link_lost = {}
    for role, s in pair["summaries"].items():
        lp = s["loop"]
        loops[role] = {"period_jitter_us": lp["period_jitter_us"], "lateness_us": lp["lateness_us"],
                       "compute_us": lp["compute_us"], "overruns": lp["overruns"], "ticks": lp["ticks"]}
        # safe-mode entries inside the experiment: the simulator's run never loses the link
        link_lost[role] = sum(1 for e in s.get("events", []) if e.get("kind") == "safe"
                              and isinstance(e.get("t_s"), (int, float))
                              and 0 <= e["t_s"] < cfg.runtime.duration_s)
    result = {
        "two_process": two, "in_process": inproc, "loop": loops,
        "link": {"one_way_delay_ms": delays, "delay_samples_used_in_process": samples,
                 "zenoh_delay_samples": dict(samples), "link_lost_events": link_lost,
                 "loss": {r: s.get("link", {}).get("loss") for r, s in pair["summaries"].items()}},
        "cpu": pair.get("cpu", {}),
        "files": {"master_log": str(pair["logs"]["master"]), "slave_log": str(pair["logs"]["slave"]),
                  "plot": str(plot)},
    }
    if can_info:
        result["can"] = can_info
        result["in_process_with_can_age"] = inproc_can_age
        result["link"]["delay_samples_with_can_age"] = can_age_samples
    else:
        result["replay"] = done["replay"]
    at_link = done["at_link"]
    lm = at_link["joints"][0] if "joints" in at_link else None
    result["in_process_measured_link"] = lm
    result["ratio_measured_link"] = _ratios(two, lm)
    if "error" in at_link:
        result["measured_link_error"] = at_link["error"]
    return result


def _measured_link_job(cfg: Config, samples: dict[str, int], logs: dict) -> tuple:
    """The `side_by_side` job of the simulator at the link the pair's `logs` measured
    (`sim.logs.metrics.measured_link`, read here: the worker gets the table, not the logs)."""
    from sim.logs.metrics import measured_link
    dt = cfg.runtime.period_s
    try:
        return (_at_measured_link, cfg, samples,
                measured_link(logs["master"], logs["slave"], dt, int(round(cfg.runtime.duration_s / dt))))
    except TeleopError as err:
        return (_at_measured_link, cfg, samples, None, str(err))


def _at_measured_link(cfg: Config, samples: dict[str, int], link: Any, why: str = "") -> dict:
    """The in-process simulator at `link` (a `sim.batch.experiment.Link`; None: there is none, for
    `why`): ``{"joints": [metrics of each joint]}``, or ``{"error": why}`` (the summary's other
    figures stand without it)."""
    if cfg.arm.urdf:
        why = "a coupled arm's simulator draws its own link"
    try:
        if link is not None and not why:
            return {"joints": _in_process_joint_metrics_at(cfg, samples, link)}
    except (TeleopError, ValueError) as err:
        why = str(err)
    return {"error": f"no simulator at the measured link: {why}"}


def _in_process_run(cfg: Config, samples: dict[str, int]) -> Any:
    """The in-process simulator on the pair's run, its link delayed by `samples`."""
    from sim.batch.experiment import run as run_sim
    return run_sim(_in_process_sim_config(cfg, samples))


def _in_process_sim_config(cfg: Config, samples: dict[str, int]) -> Config:
    """The pair's configuration for the in-process simulator, its link delayed by `samples`."""
    dt = cfg.runtime.period_s
    return with_overrides(cfg, [f"sim.duration_s={cfg.runtime.duration_s}", f"sim.dt_s={dt}",
                                f"bilateral.delay_mode={resolve_mode(cfg, networked=True)}",
                                f"link.m2s.delay_ms={samples['m2s'] * dt * 1e3}",
                                f"link.s2m.delay_ms={samples['s2m'] * dt * 1e3}"])


def delay_samples(delays: dict, dt: float) -> dict[str, int]:
    """The pair's median one-way delays (`one_way_delay_ms`) in whole samples: at least one (two
    processes cannot use each other's values of the same sample, the simulator's delay 0)."""
    return {d: max(1, int(round(delays[d]["p50_ms"] * 1e-3 / dt))) for d in ("m2s", "s2m")}


def drive_reference_config(cfg: Config, drive_cfg: Config, samples: dict[str, int],
                           age_samples: int) -> Config:
    """The in-process simulator of a pair on simulated drives, modelling what the pair has: the
    drive's plant (`sim.drives.host.sim_plant`: its SI joint through the scale factors, or
    plant.*), the side's sensing through its protocol's reply (`Protocol.reply_fields`: MIT's
    16/12-bit fields at the config's ranges, truncated), that reply's age (`age_samples`: it
    answers the previous command), at the pair's Zenoh delay of `samples`. `drive_cfg` is a
    drive's configuration (the side's file and the drive's own keys); both sides' drives are
    taken to be the joint it describes."""
    from sim.drives.host import sim_plant
    pl = sim_plant(drive_cfg)
    fields = protocols.get(cfg.actuator.kind).reply_fields(cfg.can)
    return with_overrides(_in_process_sim_config(cfg, samples), [
        f"plant.mass={pl.mass}", f"plant.damping={pl.damping}", "plant.viscous_extra=0",
        f"plant.force_coeff={pl.force_coeff}", "plant.force_coeff_error=0",
        f"plant.coulomb={pl.coulomb}", f"plant.cogging={pl.cogging}",
        f"plant.cogging_period_deg={pl.cogging_period_deg}", f"plant.load={pl.load}",
        f'measurement.fields="{fields}"', f"measurement.delay_samples={age_samples}"])


def drive_reference_metrics(cfg: Config, drive_cfg: Config, delays: dict,
                            summaries: dict[str, dict]) -> dict:
    """`drive_reference_config`'s run at the pair's measured delays (`one_way_delay_ms`) and
    measurement age (the sides' median command → reply cycles, `summaries`); its metrics, with
    the samples it used."""
    from sim.batch.experiment import run as run_sim
    from sim.drives.pair import can_measurement_age_s
    dt = cfg.runtime.period_s
    samples = delay_samples(delays, dt)
    cycles = [s.get("actuator", {}).get("cycle_us", {}) for s in summaries.values()]
    ages = [can_measurement_age_s(c["p50_us"], dt) for c in cycles if c.get("n")]
    age = max(0, int(round(max(ages) / dt))) if ages else 1
    m = run_sim(drive_reference_config(cfg, drive_cfg, samples, age)).metrics
    return {**m, "delay_samples": samples, "measurement_age_samples": age}


def _in_process_joint_metrics_at(cfg: Config, samples: dict[str, int], link: Any) -> list:
    """Each joint's metrics of the in-process simulator at the link the pair measured
    (`sim.logs.metrics.measured_link`) instead of a constant delay of `samples` (which still sets
    what the metrics take as the delay)."""
    from sim.batch.experiment import run_batch
    return run_batch([_in_process_sim_config(cfg, samples)], links=[link])[0].joint_metrics


PEAK_WINDOW_S = (0.1, 0.005)     # a stall this long before (after) a max sync error is its cause


def _stalls_at_peak(missed_at: dict, trace: dict) -> dict:
    """When a joint's max sync error fell, and the deadlines each loop missed around it
    (`PEAK_WINDOW_S`; `missed_at`: role → its ticks' (t_s, missed)): a loop's stall there sets
    the max, and no simulator replays it."""
    import numpy as np
    e = np.abs(np.asarray(trace["x_m"]) - np.asarray(trace["x_s"]))
    if not len(e):
        return {"t_s": None, "missed_deadlines": {}}
    t_peak = float(trace["t"][int(np.argmax(e))])
    missed = {}
    for role, (t, n) in missed_at.items():
        near = (t >= t_peak - PEAK_WINDOW_S[0]) & (t <= t_peak + PEAK_WINDOW_S[1])
        missed[role] = int(np.nansum(n[near]))
    return {"t_s": t_peak, "missed_deadlines": missed}


def _in_process_metrics(cfg: Config, samples: dict[str, int]) -> dict:
    return _in_process_run(cfg, samples).metrics


def _in_process_joint_metrics(cfg: Config, samples: dict[str, int]) -> list:
    return _in_process_run(cfg, samples).joint_metrics


@contextlib.contextmanager
def side_by_side(jobs: dict[str, tuple]):
    """Run each job `(function, *args)` in a worker process of its own (the summary's
    simulations and replay are single-threaded; this puts them on the machine's other cores)
    while the caller's block runs; yields the dict their results fill when the block ends.
    Where no worker can start, they run here, one after the other."""
    done: dict[str, Any] = {}

    def here() -> None:
        done.update({k: f(*a) for k, (f, *a) in jobs.items()})

    try:
        pool = ProcessPoolExecutor(max_workers=len(jobs), mp_context=mp.get_context("fork"))
    except (OSError, ValueError):
        yield done
        here()
        return
    with pool:
        futures = {k: pool.submit(f, *a) for k, (f, *a) in jobs.items()}
        yield done
        try:
            done.update({k: fut.result() for k, fut in futures.items()})
        except BrokenProcessPool:        # a worker died (out of memory, a signal): run them here
            here()


ARM_METRICS = ("max_sync_error_deg", "rms_sync_error_deg", "rms_resultant_force",
               "force_estimation_error_rms", "chattering_hf_rms")


def _ratios(two: dict, sim: dict | None) -> dict:
    """Each of `ARM_METRICS` of the two processes over the simulator's (None where either has
    none, or there is no simulator run)."""
    return {m: _ratio(two.get(m), (sim or {}).get(m)) for m in ARM_METRICS}


def _ratio(a: float, b: float) -> float | None:
    return a / b if isinstance(a, (int, float)) and isinstance(b, (int, float)) and b else None


def summarize_arm(cfg: Config, pair: dict, out: Path, how: str = "over Zenoh") -> dict:
    """An arm's pair: each joint's metrics from the two logs beside the in-process simulator's
    (the same arm, at the measured delay in whole samples), their ratios, and the loops."""
    from sim.logs.metrics import load_pair, logs_metrics
    from sim.logs.plots import plot_joints

    dt = cfg.runtime.period_s
    logs = load_pair([str(p) for p in pair["logs"].values()])
    per = [logs_metrics(logs, dt, cfg.runtime.duration_s, joint=0)]
    delays = per[0]["metrics"]["one_way_delay_ms"]
    samples = delay_samples(delays, dt)
    with side_by_side({"in_process": (_in_process_joint_metrics, cfg, samples),
                       "at_link": _measured_link_job(cfg, samples, logs)}) as done:
        per += [logs_metrics(logs, dt, cfg.runtime.duration_s, joint=k)
                for k in range(1, cfg.joints)]
    at_link = done["at_link"]
    lms = at_link.get("joints") or [None] * cfg.joints
    missed_at = {}
    for role, d in logs.items():
        a = d.arrays(f"/{role}/tick")
        missed_at[role] = (a["t_s"], a["missed"])
    joints = []
    for k, (pm, sm, lm) in enumerate(zip(per, done["in_process"], lms)):
        two = {m: v for m, v in pm["metrics"].items() if m != "one_way_delay_ms"}
        joints.append({"joint": k, "two_process": two, "in_process": sm,
                       "ratio": _ratios(two, sm),
                       "in_process_measured_link": lm,
                       "ratio_measured_link": _ratios(two, lm),
                       "max_sync_error_at": _stalls_at_peak(missed_at, pm["traces"]),
                       "stable": bool(two.get("stable")) and bool(sm.get("stable"))})
    plot = plot_joints([pm["traces"] for pm in per], out / "demo-joints.png",
                       f"two processes {how}: an arm of {cfg.joints} joints, "
                       f"{cfg.estimator.kind.upper()}, delay mode {resolve_mode(cfg, networked=True)}")
    loops, lost = {}, {}
    for role, s in pair["summaries"].items():
        lp = s["loop"]
        deadlines = lp["ticks"] + lp["overruns"]
        loops[role] = {"period_jitter_us": lp["period_jitter_us"], "lateness_us": lp["lateness_us"],
                       "compute_us": lp["compute_us"], "overruns": lp["overruns"],
                       "ticks": lp["ticks"],
                       "overrun_fraction": lp["overruns"] / deadlines if deadlines else None}
        # safe-mode spells inside the experiment (the whole arm's: one supervisor per side)
        lost[role] = sum(1 for e in s.get("events", []) if e.get("kind") == "safe"
                         and isinstance(e.get("t_s"), (int, float))
                         and 0 <= e["t_s"] < cfg.runtime.duration_s)
    extra = {"measured_link_error": at_link["error"]} if "error" in at_link else {}
    return {"joints": cfg.joints, "per_joint": joints, **extra,
            "measured_states": per[0].get("measured_states", []), "loop": loops,
            "link": {"one_way_delay_ms": delays, "delay_samples_used_in_process": samples,
                     "link_lost_events": lost,
                     "loss": {r: s.get("link", {}).get("loss") for r, s in pair["summaries"].items()}},
            "cpu": pair.get("cpu", {}),
            "files": {"master_log": str(pair["logs"]["master"]),
                      "slave_log": str(pair["logs"]["slave"]), "plot": str(plot)}}


def print_arm(cfg: Config, result: dict) -> None:
    rows = []
    for j in result["per_joint"]:
        for m in ARM_METRICS:
            rows.append([f"{j['joint']}", m, j["two_process"].get(m), j["in_process"].get(m),
                         j["ratio"][m], j["ratio_measured_link"][m]])
    print(f"An arm of {cfg.joints} joints per side, {cfg.estimator.kind.upper()}, "
          f"{cfg.runtime.duration_s:g} s in real time")
    link = "CAN + Zenoh" if cfg.actuator.kind in protocols.PROTOCOLS else "Zenoh"
    print(table(rows, ["joint", "metric", f"two processes ({link})", "in-process sim", "ratio",
                       "ratio, sim at the measured link"]))
    if "measured_link_error" in result:
        print(result["measured_link_error"])
    for role, lp in result["loop"].items():
        print(f"{role} loop: {lp['overruns']} overruns in {lp['ticks']} ticks, compute p50/p99 "
              f"{lp['compute_us']['p50']:.0f}/{lp['compute_us']['p99']:.0f} µs")
    _print_cpu(result)
    print(f"logs: {result['files']['master_log']} {result['files']['slave_log']}\n"
          f"plot: {result['files']['plot']}")


def _print_cpu(result: dict) -> None:
    cpu = result.get("cpu", {})
    if "master" in cpu and "slave" in cpu:
        print(f"CPU in steady state (fractions of one core): master {cpu['master']:.2f}, "
              f"slave {cpu['slave']:.2f}")


def _replay(pair: dict) -> dict:
    """The pair re-run in one process on its logged timing (`sim.logs.replay.check`): whether that
    gives the logged run again, and the sync error with an ideal one-sample link instead of the
    measured one, the part of a difference from the simulator that the loops' own stalls make."""
    from sim.logs.metrics import load_pair
    from sim.logs.replay import check

    try:
        c = check(load_pair([str(p) for p in pair["logs"].values()]))
    except TeleopError as err:
        return {"error": str(err)}
    except Exception as err:  # noqa: BLE001 - a diagnostic after the run must not lose its summary
        return {"error": f"{type(err).__name__}: {err}"}
    return {"identical": c["identical"], "max_abs_diff_deg": c["max_abs_diff_deg"],
            "ideal_link_max_sync_error_deg": c["sync_error"]["ideal_link"]["max_deg"],
            "missed_deadlines": {r: t["missed_deadlines"] for r, t in c["timing"].items()}}


def _serve_live(endpoint: str, quiet: bool) -> Any:
    """`--live`: one Foxglove server in this process, which both sides forward their channels
    to (`transport.live.serve_pair`); the sides stream off their loops' threads."""
    from common.runtime.cli import live_endpoint
    from transport.live import serve_pair
    live = serve_pair(*live_endpoint(endpoint))
    if not quiet:
        print(f"demo: live view of both sides at ws://{live.server.host}:{live.server.port} "
              f"(Foxglove: open a connection, Foxglove WebSocket)", file=sys.stderr)
    return live


def run(args: argparse.Namespace) -> int:
    from sim.batch.metrics import METRIC_NAMES

    overrides = list(args.overrides)
    joints = getattr(args, "joints", None)
    can = getattr(args, "can", None)
    if joints is not None:
        from sim.batch.arm import arm_overrides
        if not 1 <= joints <= 256:
            raise ConfigError(f"--joints {joints}: must be 1-256")
        if not can:                 # over CAN, run_can_pair gives each side's joints their ids
            overrides += arm_overrides(joints)
    if args.duration is not None:
        overrides.append(f"runtime.duration_s={args.duration}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    drives = args.can_drives
    bus = "drives in the sides" if drives == "in-side" else "udp_multicast"
    how = f"over CAN ({can}, {bus}) and Zenoh" if can else "over Zenoh"
    live = _serve_live(args.live, args.json) if getattr(args, "live", None) else None
    side_args = ["--live-forward", f"127.0.0.1:{live.port}"] if live else []
    prog = Progress(f"demo: master and slave {how}, real time", enabled=not args.json)
    try:
        if can:
            cfg, pair = run_can_pair(can, overrides, out, prog, drives=drives, arm=joints or 1,
                                     side_args=side_args)
        else:
            cfg = resolve_config(argparse.Namespace(config=args.config, overrides=overrides))
            pair = run_pair(cfg, overrides, args.config, out, prog,
                            role_args={r: side_args for r in ("master", "slave")})
    finally:
        if live:
            live.close()
    prog.done()
    if cfg.joints > 1:
        result = summarize_arm(cfg, pair, out, how)
        if live:
            result["live"] = live.summary()
        if args.json:
            print_json(result)
        else:
            print_arm(cfg, result)
        return 0
    result = summarize(cfg, pair, out, can)
    if live:
        result["live"] = live.summary()
    dt = cfg.runtime.period_s
    two, inproc, delays = result["two_process"], result["in_process"], result["link"]["one_way_delay_ms"]
    samples, can_info = result["link"]["delay_samples_used_in_process"], result.get("can")
    inproc_can_age = result.get("in_process_with_can_age")
    plot = result["files"]["plot"]
    loops = result["loop"]
    if args.json:
        print_json(result)
        return 0
    print(f"Paper's experiment, {cfg.estimator.kind.upper()}, wall K_e={cfg.env.stiffness}, "
          f"delay mode {resolve_mode(cfg, networked=True)}, {cfg.runtime.duration_s:g} s in real time")
    print(f"measured one-way delay (age of the remote values used), p50/p99: "
          f"m→s {delays['m2s']['p50_ms']:.2f}/{delays['m2s']['p99_ms']:.2f} ms, "
          f"s→m {delays['s2m']['p50_ms']:.2f}/{delays['s2m']['p99_ms']:.2f} ms; "
          f"in-process run uses {samples['m2s']}/{samples['s2m']} samples")
    if can_info:
        for role, c in can_info["cycle_us"].items():
            if c.get("n"):
                print(f"{role} CAN cycle (command → reply, {can}): p50/p90/p99/max {c['p50_us']:.0f}/"
                      f"{c['p90_us']:.0f}/{c['p99_us']:.0f}/{c['max_us']:.0f} µs over {c['n']} "
                      f"cycles; {can_info['counters'][role]['missed']} missed")
        print(f"CAN measurement age {can_info['measurement_age_samples']} samples (last column: "
              f"added to the link delay); operator clock {can_info['operator_clock_lead_s']:.3f} s "
              f"ahead of the runtime's")
    rows = [[k, two[k], inproc[k]] for k in METRIC_NAMES]
    head = ["metric", f"two processes ({'CAN + ' if can else ''}Zenoh)", "in-process sim"]
    if inproc_can_age is not None:
        for r, k in zip(rows, METRIC_NAMES):
            r.append(inproc_can_age[k])
        head.append("in-process, + CAN age")
    at_link = result.get("in_process_measured_link")
    if at_link is not None:
        for r, k in zip(rows, METRIC_NAMES):
            r.append(at_link.get(k))
        head.append("in-process, at the measured link")
    elif "measured_link_error" in result:
        print(result["measured_link_error"])
    print(table(rows, head))
    lost = result["link"]["link_lost_events"]
    if any(lost.values()):
        print(f"warning: the link was lost (remote state older than link.timeout_ms = "
              f"{cfg.link.timeout_ms:g} ms) {lost['master']} times at the master and "
              f"{lost['slave']} at the slave; each safe-mode spell and ramp back is in the "
              f"two-process figures and not in the simulator's")
    rp = result.get("replay")
    if rp and "error" in rp:
        print(f"replay of the logs: not possible ({rp['error']})")
    elif rp:
        print(f"replayed in one process on the logged timing: "
              f"{'identical to the run' if rp['identical'] else 'DIFFERS from the run (a bug: please report)'}"
              f"; with an ideal one-sample link instead, max sync error "
              f"{rp['ideal_link_max_sync_error_deg']:.4g} deg (teleop log replay for more)")
    for role, lp in loops.items():
        j = lp["period_jitter_us"]
        print(f"{role} loop at {1 / dt:.0f} Hz: period jitter p50/p99/max {j['p50']:.0f}/"
              f"{j['p99']:.0f}/{j['max']:.0f} µs, {lp['overruns']} overruns in {lp['ticks']} ticks")
    _print_cpu(result)
    print(f"logs: {pair['logs']['master']} {pair['logs']['slave']}\nplot: {plot}")
    return 0
