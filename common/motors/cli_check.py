"""`teleop can check`: one motor, step by step, within bounds it enforces.

1. Where the drive has registers to read (Damiao: PMAX/VMAX/TMAX, MST_ID, CTRL_MODE), read them
   and fail, before anything is enabled, if they differ from teleop's config
   (`Protocol.check_registers`).
2. Enable, then (with `--expect +` or `-`) watch while you move the joint by hand in the
   direction you call + (or −) — the motor holds zero torque: a joint that reads the other way
   has the wrong `can.direction`, which no motion under its own torque can reveal (the sign
   flips both the command and the measurement).
3. A torque ramp toward + (toward − for a negative --torque-nm) from 0 to |--torque-nm| over
   --duration-s, scaled down as the joint nears --max-angle-deg / 2 or --max-speed-rad-s and
   stopped at 90 % of either, then braking (the ramp's torque against the motion) until the
   joint is still, then disable. Braking from the trigger point takes at most the distance the
   ramp took to get there, so the joint stays within --max-angle-deg; a light unloaded rotor
   stops at the speed bound long before the drive's velocity limit, a heavy one at the end of
   the ramp.

It asks for Enter before it enables anything (`--yes` skips it). Passes (exit 0) if every
step did; the report names what failed otherwise, one line each.
"""

from __future__ import annotations

import argparse
import json
import math
import time

from common.actuator import open_actuator
from common.errors import ActuatorError, ConfigError

from common.motors import protocols
from common.motors.cli_common import (add_bus_arguments, add_confirm_argument, config_from,
                                      confirm_motion, motor_text, protocol_of)
from common.runtime.signals import raise_on_sigterm

TORQUE_CAP_NM = 1.0          # a check needs little torque; more is an identify or a run
LET_GO_S = 1.0               # after the hand motion, time to let go of the joint
TRIGGER = 0.9                # share of a bound at which the ramp stops (the push fades to it)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--torque-nm", type=float, default=0.05,
                   help="peak torque of the ramp at the drive (N·m; the sign picks the "
                        "direction; 0 < |T| ≤ min(can.max_torque_nm, 1))")
    p.add_argument("--duration-s", type=float, default=1.0, help="length of the ramp (0.05-5 s)")
    p.add_argument("--max-angle-deg", type=float, default=10.0,
                   help="the check keeps the joint within this of where it started (deg, "
                        "controller units)")
    p.add_argument("--max-speed-rad-s", type=float,
                   help="the ramp stops at this drive speed (default: the smaller of 2 rad/s and "
                        "half can.max_velocity_rad_s; must be below can.max_velocity_rad_s)")
    p.add_argument("--min-motion-deg", type=float, default=0.3,
                   help="least motion that counts as moving (deg)")
    p.add_argument("--expect", choices=("+", "-"),
                   help="direction check: move the joint by hand this way when asked")
    p.add_argument("--expect-window-s", type=float, default=5.0,
                   help="how long to wait for the hand motion")
    p.add_argument("--expect-deg", type=float, default=2.0,
                   help="hand motion needed to judge the direction (deg)")
    p.add_argument("--period-s", type=float, default=0.001, help="command period")
    p.add_argument("--no-motion", action="store_true",
                   help="do not require motion (a blocked or heavily loaded joint)")
    p.add_argument("--skip-registers", action="store_true",
                   help="Damiao: do not read and compare the drive's registers")
    add_confirm_argument(p)
    p.add_argument("--json", action="store_true")


class Bounds:
    """The check's own limits, checked against the config at start."""

    def __init__(self, args: argparse.Namespace, c) -> None:
        t = args.torque_nm
        t_cap = min(c.max_torque_nm, TORQUE_CAP_NM)
        if not (math.isfinite(t) and 0 < abs(t) <= t_cap):
            raise ConfigError(f"--torque-nm {t}: must be non-zero with |T| ≤ {t_cap:g} N·m "
                              f"(the smaller of can.max_torque_nm and {TORQUE_CAP_NM:g})")
        if not 0.05 <= args.duration_s <= 5.0:
            raise ConfigError(f"--duration-s {args.duration_s}: must be in [0.05, 5] s")
        v = args.max_speed_rad_s
        if v is None:
            v = min(2.0, 0.5 * c.max_velocity_rad_s)
        if not 0 < v < c.max_velocity_rad_s:
            raise ConfigError(f"--max-speed-rad-s {v}: must be > 0 and below "
                              f"can.max_velocity_rad_s = {c.max_velocity_rad_s:g}")
        if not 0 < args.max_angle_deg <= 90:
            raise ConfigError(f"--max-angle-deg {args.max_angle_deg}: must be in (0, 90]")
        if not 0 < args.min_motion_deg < args.max_angle_deg / 2:
            raise ConfigError(f"--min-motion-deg {args.min_motion_deg}: must be > 0 and below "
                              f"half of --max-angle-deg")
        if not 0.0001 <= args.period_s <= 0.01:
            raise ConfigError(f"--period-s {args.period_s}: must be in [0.0001, 0.01] s")
        if args.expect and not (0 < args.expect_deg <= 90 and 0 < args.expect_window_s <= 60):
            raise ConfigError(f"--expect-deg {args.expect_deg} / --expect-window-s "
                              f"{args.expect_window_s}: need 0 < deg ≤ 90, 0 < s ≤ 60")
        self.torque_nm = abs(t)
        self.sign = 1.0 if t > 0 else -1.0
        self.speed_rad_s = v
        self.angle_deg = args.max_angle_deg


def read_registers(cfg, proto: str, report: dict, problems: list[str]) -> None:
    """The drive's registers against the config, where the drive has registers to read."""
    got = protocols.get(proto).check_registers(cfg)
    if got is None:
        return
    have, found, warning = got
    if have:
        report["registers"] = have
    problems.extend(found)
    if warning:
        report["warning"] = warning


class _Loop:
    """A paced command loop that keeps the feedback of each tick."""

    def __init__(self, m, period_s: float, to_rad_s: float) -> None:
        self.m, self.period, self.k = m, period_s, to_rad_s
        self.t0 = time.perf_counter()
        self.i = 0
        self.fresh = 0
        self.peak_speed = 0.0

    def tick(self, u: float):
        fb = self.m.read()
        self.fresh += fb.fresh
        if fb.fault:
            raise ActuatorError(fb.fault)
        self.peak_speed = max(self.peak_speed, abs(fb.velocity) * self.k)
        self.m.command(u)
        self.i += 1
        delay = self.t0 + self.i * self.period - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        return fb


def expect_phase(loop: _Loop, args, b: Bounds, c, report: dict, problems: list[str]) -> None:
    want = 1.0 if args.expect == "+" else -1.0
    if not args.json:
        print(f"now move the joint by hand in its {args.expect} direction by a few degrees "
              f"(within {args.expect_window_s:g} s)", flush=True)
    x0 = loop.tick(0.0).position
    moved = 0.0
    n = max(1, round(args.expect_window_s / loop.period))
    for _ in range(n):
        moved = loop.tick(0.0).position - x0
        if abs(moved) >= args.expect_deg:
            break
    report["hand_moved_deg"] = round(moved, 3)
    if abs(moved) < args.expect_deg:
        problems.append(f"direction not checked: the joint moved {moved:.2f} deg in "
                        f"{args.expect_window_s:g} s, less than --expect-deg {args.expect_deg:g}")
        return
    if moved * want < 0:
        problems.append(f"wrong direction: moved by hand toward {args.expect}, the joint read "
                        f"{moved:+.2f} deg; set can.direction = {-c.direction} "
                        f"(is {c.direction})")
        return
    if not args.json:
        print("direction OK; let go of the joint", flush=True)
    # wait until the hand is off: a grace time first (a joint held still by the hand looks
    # like a released one), then until it is still
    still = 0
    for i in range(round((LET_GO_S + 2.0) / loop.period)):
        fb = loop.tick(0.0)
        still = still + 1 if abs(fb.velocity) * loop.k < 0.05 else 0
        if i * loop.period >= LET_GO_S and still * loop.period >= 0.2:
            break


def torque_phase(loop: _Loop, args, b: Bounds, c, report: dict) -> None:
    # command(u) applies direction · u · torque_nm_per_unit at the drive, which is
    # u · torque_nm_per_unit in the controller's sense: u = b.sign · T / torque_nm_per_unit
    per_nm = b.sign / c.torque_nm_per_unit
    x0 = loop.tick(0.0).position
    n = max(1, round(args.duration_s / loop.period))
    stop = "ramp end"
    level = 0.0
    fb = None
    fb = loop.tick(0.0)
    for i in range(n):
        level = b.torque_nm * (i + 1) / n
        # the push fades out toward each bound: near one the torque is small, so a stall of the
        # host (the drive holds the last torque meanwhile) cannot carry the joint far past it
        angle_left = 1.0 - abs(fb.position - x0) / (b.angle_deg / 2)
        speed_left = 1.0 - abs(fb.velocity) * loop.k / b.speed_rad_s
        if angle_left <= 1.0 - TRIGGER:
            stop = "angle bound"
            break
        if speed_left <= 1.0 - TRIGGER:
            stop = "speed bound"
            break
        fb = loop.tick(level * per_nm * max(0.0, angle_left) * max(0.0, speed_left))
    moved = fb.position - x0
    peak = loop.peak_speed
    # brake: torque against the motion, at most the level reached, until still or reversed
    sense = 1.0 if fb.velocity >= 0 else -1.0
    for _ in range(round(1.0 / loop.period)):
        v = fb.velocity * loop.k
        if abs(v) < 0.02 or v * sense < 0:
            break
        fb = loop.tick(-sense * level / c.torque_nm_per_unit)
    fb = loop.tick(0.0)
    report.update(stop=stop, torque_reached_nm=round(level * b.sign, 4),
                  moved_deg=round(moved, 4), final_deg=round(fb.position - x0, 4),
                  peak_speed_rad_s=round(peak, 3), max_speed_rad_s=b.speed_rad_s,
                  max_angle_deg=b.angle_deg)


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    proto = protocol_of(args, cfg)
    c = cfg.can
    b = Bounds(args, c)
    raise_on_sigterm()
    report: dict = {"protocol": proto, "bus": f"{c.interface}:{c.channel}",
                    "torque_nm": args.torque_nm}
    problems: list[str] = []
    if not args.skip_registers:
        read_registers(cfg, proto, report, problems)
    if not problems:
        spec = protocols.get(proto)
        confirm_motion(args, f"check will enable {motor_text(spec, c)} and push it with up to "
                             f"{b.torque_nm:g} N·m, within {b.angle_deg:g} deg")
        with open_actuator(proto, cfg, "check") as m:
            report["motor"] = m.label
            loop = _Loop(m, args.period_s, 1.0 / c.position_deg_per_rad)
            try:
                m.enable()
                if args.expect:
                    expect_phase(loop, args, b, c, report, problems)
                if not problems:
                    torque_phase(loop, args, b, c, report)
            except ActuatorError as err:
                report["error"] = str(err)
                problems.append(str(err))
            finally:
                m.disable()
            report.update(commands=loop.i, fresh_reads=loop.fresh)
            st = m.status()
            report.update(fault=st.get("fault", ""), clamped=st.get("clamped", 0))
    moved = report.get("moved_deg")
    if moved is not None and not args.no_motion and moved * b.sign < args.min_motion_deg:
        problems.append(f"no motion in the commanded direction (moved {moved} deg, need "
                        f"{args.min_motion_deg:g}); check the load or the wiring, or use "
                        f"--no-motion")
    if "final_deg" in report and abs(report["final_deg"]) > b.angle_deg:
        problems.append(f"the joint ended {report['final_deg']} deg from its start, beyond "
                        f"--max-angle-deg {b.angle_deg:g} (a load pulling it, or too little "
                        f"braking torque)")
    if "peak_speed_rad_s" in report and report["peak_speed_rad_s"] >= c.max_velocity_rad_s:
        problems.append(f"the joint reached {report['peak_speed_rad_s']} rad/s, the velocity "
                        f"limit can.max_velocity_rad_s = {c.max_velocity_rad_s:g}")
    if not args.expect:
        report["direction"] = ("not checked: can.direction is only checked with --expect + "
                               "(or -) and a hand motion")
    report["ok"] = not problems
    report["problems"] = problems
    if args.json:
        print(json.dumps(report))
    else:
        print(f"check of {report.get('motor', proto)}: {'OK' if not problems else 'FAILED'}")
        for k, v in report.items():
            if k not in ("motor", "ok", "problems"):
                print(f"  {k}: {v}")
        for p in problems:
            print(f"  problem: {p}")
    return 0 if not problems else 1
