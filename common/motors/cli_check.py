"""`teleop can check`: enable one motor, apply a small torque, read back, disable, report.

Passes (exit 0) if the motor enabled, answered, moved the commanded way (unless --no-motion) and
ended without a fault; the report names what failed otherwise.
"""

from __future__ import annotations

import argparse
import json
import time

from common.actuator import open_actuator
from common.errors import ActuatorError

from common.motors.cli_common import add_bus_arguments, config_from, protocol_of
from common.runtime.signals import raise_on_sigterm


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--torque-nm", type=float, default=0.05,
                   help="torque at the drive during the check (default 0.05 N·m)")
    p.add_argument("--duration-s", type=float, default=0.3, help="how long to apply it")
    p.add_argument("--period-s", type=float, default=0.001, help="command period")
    p.add_argument("--no-motion", action="store_true",
                   help="do not require motion (a blocked or heavily loaded joint)")
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    proto = protocol_of(args, cfg)
    c = cfg.can
    u = c.direction * args.torque_nm / c.torque_nm_per_unit     # drive torque → force units
    raise_on_sigterm()
    report: dict = {"protocol": proto, "bus": f"{c.interface}:{c.channel}",
                    "torque_nm": args.torque_nm}
    with open_actuator(proto, cfg, "check") as m:
        report["motor"] = m.label
        try:
            m.enable()
            fb0 = m.read()
            n = max(1, round(args.duration_s / args.period_s))
            t0 = time.perf_counter()
            fresh = 0
            for i in range(n):
                fresh += m.read().fresh
                m.command(u)
                delay = t0 + (i + 1) * args.period_s - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            fb1 = m.read()
            m.disable()
            report.update(enabled=True, start_deg=round(fb0.position, 4),
                          end_deg=round(fb1.position, 4),
                          moved_deg=round(fb1.position - fb0.position, 4),
                          velocity_deg_s=round(fb1.velocity, 3), commands=n, fresh_reads=fresh)
        except ActuatorError as err:
            report.update(error=str(err))
        report.update({k: v for k, v in m.status().items() if k != "enabled"})
    moved = report.get("moved_deg", 0.0)
    want = 1.0 if args.torque_nm * c.direction >= 0 else -1.0
    problems = []
    if "error" in report:
        problems.append(report["error"])
    elif not args.no_motion and moved * want <= 0:
        problems.append(f"no motion in the commanded direction (moved {moved} deg); check "
                        f"can.direction, the load, or use --no-motion")
    report["ok"] = not problems
    if args.json:
        print(json.dumps(report))
    else:
        print(f"check of {report.get('motor', proto)}: {'OK' if not problems else 'FAILED'}")
        for k, v in report.items():
            if k not in ("motor", "ok"):
                print(f"  {k}: {v}")
        for p in problems:
            print(f"  problem: {p}")
    return 0 if not problems else 1
