"""`teleop bench faults`: how long each fault of a motor's bus takes to stop the motor, with the
shipped motor file's limits (deploy/master-can-dm4310.toml, master-can-odrive.toml), the real
driver and a simulated drive on python-can's `virtual` bus, at the loop's period. docs/safety.md
quotes the figures.

Each run enables the drive, commands a small torque at 1 kHz for a warm-up, injects the fault,
and goes on ticking: `read()`, then `command()`, as the side's loop does. The figure is the time
from the injection to the first tick that sees the safe stop (the driver's one-line reason), or
for the drive's own watchdog, to the simulated drive disabling itself. The faults:

- replies stop (cable pulled, supply cut by the e-stop, a drive that resets: it is silent while
  it boots): the missed-reply limit, `can.max_missed_replies` × the period + `reply_timeout_s`;
- bus errors (a bus-off, error frames): `can.max_bus_errors` errors, one per frame;
- the drive disabled from elsewhere (another process's disable frame, a drive that rebooted
  faster than the missed-reply limit): its next reply says disabled (Damiao status 0; ODrive's
  heartbeat leaves closed loop);
- the host's loop stalls (its process alive): the driver's own thread, `can.watchdog_timeout_s`;
- the host is killed or frozen whole, or the cable is pulled, seen from the drive: no command
  arrives and nothing on the host can act: the drive's own watchdog (Damiao TIMEOUT =
  `can.drive_timeout_ms`, an ODrive's watchdog; here the simulated ODrive's, 50 ms), measured with
  the host watchdog out of the way (10 s).

A run whose motor stops before the injection (a stall of the host past the file's limits during
the enable or the warm-up), or whose loop then stalls past the host watchdog before the fault is
detected, measures nothing: it is made again, up to `SPOILED_TRIES` times, and
counted as spoiled in the output.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import uuid
from pathlib import Path
from typing import Any, Callable

import can

from common.actuator import open_actuator
from common.config import load_config
from common.errors import ActuatorError, TeleopError
from common.motors import protocols
from common.motors.driver import to_message
from common.packet import FAULT_HOST_WATCHDOG
from common.runtime.faults import classify

ROOT = Path(__file__).resolve().parents[2]
FAULTS = ("replies stop", "bus errors", "disabled from elsewhere", "host loop stalls",
          "host killed")
WARMUP_S = 0.2
SPOILED_TRIES = 5             # runs a stall of the host stopped before the injection, at most
LIMIT_S = 2.0                 # a fault not seen within this is reported as not stopped
U = 0.5                       # force units: a small torque, held


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--protocols", default=",".join(protocols.names()),
                   help="comma-separated, each with its shipped master motor file (deploy/)")
    p.add_argument("--runs", type=int, default=5, help="runs per fault")
    p.add_argument("--period-s", type=float, default=0.001, help="the loop's period (1 kHz)")
    p.add_argument("--json", action="store_true")


def _config(protocol: str, period_s: float, fault: str = "") -> Any:
    sets = ['can.interface="virtual"', f'can.channel="faults-{uuid.uuid4().hex[:10]}"',
            f"runtime.period_s={period_s}"]
    # the simulated drive's own watchdog, as odrivetool sets an ODrive's (a Damiao's TIMEOUT is
    # written at enable from can.drive_timeout_ms)
    sets.append("can.sim.timeout_s=0.05")
    if fault == "host killed":        # nothing of the host acts: only the drive's watchdog
        sets.append("can.watchdog_timeout_s=10")
    return load_config(ROOT / protocols.get(protocol).motor_file, sets)


def _tick_until(motor: Any, period_s: float, done: Callable[[], bool] | None = None
                ) -> tuple[float, str]:
    """Tick from now until the driver stops the motor (or `done()`); (seconds, reason)."""
    t0 = time.perf_counter()
    k = 0
    while (now := time.perf_counter()) - t0 < LIMIT_S:
        try:
            fb = motor.read()
            if fb.fault:
                return now - t0, fb.fault
            motor.command(U)
        except ActuatorError as err:
            return time.perf_counter() - t0, str(err)
        if done is not None and done():
            return time.perf_counter() - t0, ""
        k += 1
        while (d := t0 + k * period_s - time.perf_counter()) > 0:
            time.sleep(d)
    return float("nan"), "not stopped"


def _foreign_disable(protocol: str, cfg: Any) -> None:
    """What `teleop can scan` or another process's disable sends, from a bus handle of its own."""
    c = cfg.can
    with can.Bus(interface="virtual", channel=c.channel) as other:
        for f in protocols.get(protocol).disable_frames(c):
            other.send(to_message(f))


class Spoiled(Exception):
    """The motor stopped before the fault was injected: the host stalled past a limit."""


def one_run(protocol: str, fault: str, period_s: float) -> dict[str, Any]:
    """One injection; `Spoiled` when the warm-up did not run clean."""
    from sim.drives.host import make_sim_can_motor
    cfg = _config(protocol, period_s, fault)
    sim = make_sim_can_motor(protocol, cfg).start()
    motor = open_actuator(protocol, cfg, "bench")
    try:
        try:
            motor.enable()
        except ActuatorError as err:
            raise Spoiled(str(err)) from None
        _, early = _tick_until(motor, period_s, done=_after(WARMUP_S))
        if early:
            raise Spoiled(early)
        if fault in ("host loop stalls", "host killed"):
            key = "drive_s" if fault == "host killed" else "host_s"
            stopped = (lambda: not sim.is_enabled()) if key == "drive_s" else \
                (lambda: bool(motor.read().fault))
            t0 = time.perf_counter()
            while not stopped() and time.perf_counter() - t0 < LIMIT_S:
                time.sleep(0.0002)
            s = time.perf_counter() - t0
            try:
                seen = motor.read().fault
            except ActuatorError as err:
                seen = str(err)
            reason = seen if key == "host_s" else "the drive disabled itself" + (
                f"; the host read then: {seen}" if seen else "")
            return {key: s if s < LIMIT_S else float("nan"), "reason": reason}
        if fault == "replies stop":
            sim.inject("no_reply")
        elif fault == "bus errors":
            sim.inject("bus_error")
        else:
            _foreign_disable(protocol, cfg)
        s, reason = _tick_until(motor, period_s)
        if classify(reason) == FAULT_HOST_WATCHDOG:
            # the host's own watchdog came first: the loop stalled past it, and the injected
            # fault's detection was not what stopped the motor
            raise Spoiled(reason)
        return {"host_s": s, "reason": reason}
    finally:
        motor.close()
        sim.stop()


def _after(seconds: float) -> Callable[[], bool]:
    end = time.perf_counter() + seconds
    return lambda: time.perf_counter() >= end


def summarise(runs: list[dict[str, Any]], key: str) -> dict[str, float]:
    xs = sorted(r[key] * 1e3 for r in runs if r.get(key) == r.get(key))
    if not xs:
        return {"n": 0}
    return {"n": len(xs), "min_ms": xs[0], "median_ms": statistics.median(xs), "max_ms": xs[-1]}


def bench(names: list[str], runs: int, period_s: float) -> dict[str, Any]:
    out: dict[str, Any] = {"period_s": period_s, "runs": runs, "protocols": {}}
    for proto in names:
        cfg = _config(proto, period_s)
        c = cfg.can
        spec = protocols.get(proto)
        res: dict[str, Any] = {"file": spec.motor_file, "limits": {
            "max_missed_replies": c.max_missed_replies, "reply_timeout_s": c.reply_timeout_s,
            "max_bus_errors": c.max_bus_errors, "watchdog_timeout_s": c.watchdog_timeout_s,
            "drive_timeout_ms": spec.drive_watchdog_s(c) * 1e3}}
        for fault in FAULTS:
            got, spoiled = [], []
            while len(got) < runs and len(spoiled) < SPOILED_TRIES:
                try:
                    got.append(one_run(proto, fault, period_s))
                except Spoiled as err:
                    spoiled.append(str(err))
            if not got:
                raise TeleopError(f"bench faults: {proto} {fault!r}: every run stopped before the "
                                  f"fault was injected ({spoiled[-1]}); the host stalls past the "
                                  f"file's limits: run it on a quieter machine")
            who = "drive" if fault == "host killed" else "host"
            res[fault] = {who: summarise(got, f"{who}_s"), "reason": got[-1]["reason"],
                          "spoiled": len(spoiled)}
        out["protocols"][proto] = res
    return out


def _fmt(s: dict[str, float]) -> str:
    if not s.get("n"):
        return "not seen"
    return f"{s['median_ms']:.1f} ms (min {s['min_ms']:.1f}, max {s['max_ms']:.1f})"


def run(args: argparse.Namespace) -> int:
    from common.errors import ConfigError
    names = [p.strip() for p in args.protocols.split(",") if p.strip()]
    bad = [p for p in names if p not in protocols.PROTOCOLS]
    if bad or not names or args.runs < 1 or not args.period_s > 0:
        raise ConfigError(f"--protocols {args.protocols!r}: each one of "
                          f"{', '.join(protocols.names())}; --runs >= 1, --period-s > 0")
    import logging
    logging.getLogger("teleop.can").setLevel(logging.CRITICAL)    # each safe stop is a figure here
    res = bench(names, args.runs, args.period_s)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    for proto, r in res["protocols"].items():
        print(f"{proto} ({r['file']}; {json.dumps(r['limits'])}), {args.runs} runs each, "
              f"time from the fault to the stop:")
        for fault in FAULTS:
            e = r[fault]
            who = "drive" if "drive" in e else "host"
            spoiled = f" ({e['spoiled']} runs spoiled by a stall before the fault)" \
                if e["spoiled"] else ""
            print(f"  {fault:24s} {who} {_fmt(e[who])}  [{e['reason']}]{spoiled}")
    return 0
