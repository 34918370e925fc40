"""`teleop can identify`: excite one motor within bounds, fit inertia, viscous and Coulomb
friction, print a TOML fragment (or, with --json, the figures).

First a probe: a slow torque ramp from rest that stops at a third of the speed bound gives the
breakaway torque and a rough inertia; from them the main pass — the relay excitation of
`common.motors.identify` — picks torque levels that all beat the friction and make each phase
long enough to fit well (a light rotor gets little torque, a heavy one more); the fit is on the
main pass, about PROBE_S + --duration-s in all. It asks for Enter before the first motion
(`--yes` skips it) and, on a terminal, shows one progress line while it runs (`--progress`: the
side's status line rules, `common.runtime.console`). Bounds enforced throughout: |torque| ≤ --torque-nm
(≤ can.max_torque_nm), the joint within --max-angle-deg of where it started and below
--max-speed-rad-s; the relay keeps inside them with a margin, and crossing one anyway stops the
run (exit 1). On every exit path — done, a bound, a drive fault, Ctrl-C, SIGTERM — the motor is
braked and disabled (the actuator's close() disables in any case).

The figures are at the joint in SI as the controller sees it (rad = deg / can.position_deg_per_rad,
so any gearing folded into that factor is included). The fragment gives them also in the
paper's units of `nominal.*` (M = J / (k_t · k_θ), B = b / (k_t · k_θ), with k_t =
can.torque_nm_per_unit, k_θ = can.position_deg_per_rad). The fragment is an [identified] section
and gains.derive = "identified", which derive the nominal model and the gains from it
(common.control.derive); --write FILE also writes it to a file to compose with --config.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from common.actuator import open_actuator
from common.errors import ActuatorError, ConfigError
from common.motors import identify as ident, protocols
from common.motors.cli_common import (add_bus_arguments, add_confirm_argument, config_from,
                                      confirm_motion, motor_text, protocol_of)
from common.runtime.console import CLEAR, STATUS_MODES, status_on
from common.runtime.signals import raise_on_sigterm

ANGLE_MARGIN = 0.6           # the relay aims at this share of the angle bound
SPEED_MARGIN = 0.5           # and of the speed bound (a host stall, the torque held meanwhile,
                            # must not carry it past the bound)
PROBE_S = 2.0               # the probe ramp reaches --torque-nm in this time
PROBE_SPEED = 0.3           # the probe ends at this share of the relay's speed
PROBE_MOVING = 0.03         # share of the relay's speed that counts as moving
ACCEL_TIME_S = 0.2
STALE_TICKS = 5             # ticks without a fresh state after which the torque is held at 0
PROGRESS_S = (0.2, 1.0)     # the progress line's period: redrawn on a terminal, else a line


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--torque-nm", type=float,
                   help="largest torque (N·m; default the smaller of 0.3 and can.max_torque_nm)")
    p.add_argument("--max-angle-deg", type=float, default=30.0,
                   help="the joint stays within this of where it started (controller deg)")
    p.add_argument("--max-speed-rad-s", type=float,
                   help="the joint stays below this (default the smaller of 3 rad/s and half "
                        "can.max_velocity_rad_s)")
    p.add_argument("--duration-s", type=float, default=4.0, help="main pass length (1-30 s)")
    p.add_argument("--window-s", type=float, default=0.05, help="fit window (s)")
    p.add_argument("--period-s", type=float, default=0.001, help="command period")
    p.add_argument("--skip-registers", action="store_true",
                   help="Damiao: do not read and compare the drive's registers first")
    add_confirm_argument(p)
    p.add_argument("--progress", choices=STATUS_MODES, default="auto",
                   help="a progress line on stderr while it runs: auto (on a terminal only, "
                        "redrawn), always (also on a pipe: a line a second), never")
    p.add_argument("--json", action="store_true")
    p.add_argument("--write", metavar="FILE.toml",
                   help="also write the fragment ([identified], gains.derive) to this file, to "
                        "add with --config after the motor file")


class Limits:
    def __init__(self, args: argparse.Namespace, c) -> None:
        t = args.torque_nm if args.torque_nm is not None else min(0.3, c.max_torque_nm)
        if not (math.isfinite(t) and 0 < t <= c.max_torque_nm):
            raise ConfigError(f"--torque-nm {t}: must be in (0, can.max_torque_nm = "
                              f"{c.max_torque_nm:g}] N·m")
        v = args.max_speed_rad_s if args.max_speed_rad_s is not None else \
            min(3.0, 0.5 * c.max_velocity_rad_s)
        if not (math.isfinite(v) and 0 < v < c.max_velocity_rad_s):
            raise ConfigError(f"--max-speed-rad-s {v}: must be > 0 and below "
                              f"can.max_velocity_rad_s = {c.max_velocity_rad_s:g}")
        a = args.max_angle_deg
        if not (math.isfinite(a) and 1.0 <= a <= 180.0):
            raise ConfigError(f"--max-angle-deg {a}: must be in [1, 180]")
        if not 1.0 <= args.duration_s <= 30.0:
            raise ConfigError(f"--duration-s {args.duration_s}: must be in [1, 30] s")
        if not 0.005 <= args.window_s <= 0.5:
            raise ConfigError(f"--window-s {args.window_s}: must be in [0.005, 0.5] s")
        if not 0.0001 <= args.period_s <= 0.01:
            raise ConfigError(f"--period-s {args.period_s}: must be in [0.0001, 0.01] s")
        self.torque_nm, self.speed_rad_s = t, v
        self.angle_rad = a / c.position_deg_per_rad


class Run:
    """The paced loop, the records and the hard bounds."""

    def __init__(self, m, c, lim: Limits, period_s: float) -> None:
        self.m, self.c, self.lim, self.period = m, c, lim, period_s
        self.k = 1.0 / c.position_deg_per_rad            # controller deg → rad
        self.t_cmd: list[float] = []
        self.tau: list[float] = []
        self.t_fb: list[float] = []
        self.xs: list[float] = []
        self.vs: list[float] = []
        self.x0 = 0.0
        self.peak_angle = 0.0
        self.peak_speed = 0.0
        self.peak_torque = 0.0
        self.next = time.perf_counter()
        self.x = self.v = 0.0
        self.stale = 0
        self.stage = ("starting", time.perf_counter(), 0.0)     # (what, since, planned s)

    def enter(self, what: str, planned_s: float) -> None:
        self.stage = (what, time.perf_counter(), planned_s)

    def tick(self, tau_nm: float) -> None:
        fb = self.m.read()
        if fb.fault:
            raise ActuatorError(fb.fault)
        x, v = fb.position * self.k - self.x0, fb.velocity * self.k
        self.stale = 0 if fb.fresh else self.stale + 1
        if self.stale > STALE_TICKS:
            tau_nm = 0.0            # no news of the joint: do not push it blind
        if fb.fresh:
            self.t_fb.append(fb.t_ns * 1e-9)
            self.xs.append(x)
            self.vs.append(v)
        self.x, self.v = x, v
        self.peak_angle = max(self.peak_angle, abs(x))
        self.peak_speed = max(self.peak_speed, abs(v))
        if abs(x) > self.lim.angle_rad:
            kp = self.c.position_deg_per_rad
            raise BoundReached(f"angle {x * kp:.2f} deg from the start beyond --max-angle-deg "
                               f"{self.lim.angle_rad * kp:g}")
        if abs(v) > self.lim.speed_rad_s:
            raise BoundReached(f"speed {v:.3f} rad/s beyond --max-speed-rad-s "
                               f"{self.lim.speed_rad_s:g}")
        tau_nm = max(-self.lim.torque_nm, min(self.lim.torque_nm, tau_nm))
        self.peak_torque = max(self.peak_torque, abs(tau_nm))
        # command(u) applies direction · u · k_t at the drive: u · k_t in the controller's sense
        self.m.command(tau_nm / self.c.torque_nm_per_unit)
        self.t_cmd.append(time.perf_counter())
        self.tau.append(tau_nm)
        self.next += self.period
        delay = self.next - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        else:
            self.next = time.perf_counter()

    def relay(self, p: ident.RelayParams, seconds: float) -> int:
        """Run the relay for `seconds`; index of the first command of this pass."""
        first = len(self.t_cmd)
        st = ident.RelayState(t0=time.perf_counter(), v0=self.v)
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            st, tau = ident.relay_step(st, p, time.perf_counter(), self.x, self.v)
            self.tick(tau)
        return first

    def ramp(self, seconds: float, speed_rad_s: float, angle_rad: float) -> int:
        """A slow torque ramp from 0 toward --torque-nm, until the joint reaches `speed_rad_s`
        or `angle_rad`; index of its first command."""
        first = len(self.t_cmd)
        t0 = time.perf_counter()
        while (el := time.perf_counter() - t0) < seconds:
            if abs(self.v) >= speed_rad_s or abs(self.x) >= angle_rad:
                break
            self.tick(self.lim.torque_nm * el / seconds)
        return first

    def brake(self, torque_nm: float, seconds: float = 1.0) -> None:
        """`torque_nm` against the motion until the joint is still or turns: the torque it was
        moved with, so each tick changes the speed no more than while it accelerated (a
        feedback gain would need the inertia to be stable)."""
        end = time.perf_counter() + seconds
        sense = math.copysign(1.0, self.v)
        while time.perf_counter() < end and abs(self.v) > 0.01 and self.v * sense > 0:
            self.tick(-sense * torque_nm)
        self.tick(0.0)

    def arrays(self, first_cmd: int, end_cmd: int | None = None):
        """Commands [first_cmd, end_cmd) and the states between the first and the last.

        MIT (request/response): a reply holds the drive's state when the command it answers
        arrived, which is also when that command's torque began: the state is stamped with that
        command's time, so a reply delayed by the bus or a busy host shifts neither. The command
        it answers is the one sent closest to a median command → reply cycle before it arrived
        (the last one before it, when the cycle is shorter than a period). ODrive's cyclic
        estimates are stamped when they arrived."""
        end = len(self.t_cmd) if end_cmd is None else end_cmd
        t_all = np.asarray(self.t_cmd)
        t = np.asarray(self.t_fb)
        if getattr(self.m, "replies_answer_commands", False):
            cycle = _cycle_s(self.m)
            sent = t - (cycle if math.isfinite(cycle) else 0.0)
            k = np.searchsorted(t_all, sent, side="left")
            lo, hi = np.clip(k - 1, 0, len(t_all) - 1), np.clip(k, 0, len(t_all) - 1)
            k = np.where(np.abs(t_all[hi] - sent) < np.abs(t_all[lo] - sent), hi, lo)
            k = np.minimum(k, np.searchsorted(t_all, t, side="right") - 1)   # sent before it
            t = np.where(k >= 0, t_all[np.maximum(k, 0)], -np.inf)
        t_cmd = t_all[first_cmd:end]
        sel = (t >= t_cmd[0]) & (t <= t_cmd[-1])
        return (t_cmd, np.asarray(self.tau[first_cmd:end]), t[sel], np.asarray(self.xs)[sel],
                np.asarray(self.vs)[sel])


class BoundReached(ActuatorError):
    pass


class Progress:
    """One line on stderr about a `Run`, from a thread of its own (a slow terminal never holds
    the loop): the stage, its time, the joint's angle, speed and torque, the time so far of the
    whole run's `total_s`. Redrawn on a terminal; a plain line a second on another stream."""

    def __init__(self, run: Run, mode: str, total_s: float, stream=None) -> None:
        self.run, self.total_s = run, total_s
        self.stream = stream if stream is not None else sys.stderr
        self.on = status_on(mode, self.stream, False)
        self.redraw = self.on and bool(getattr(self.stream, "isatty", lambda: False)())
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="identify-progress", daemon=True)
        self.t0 = time.perf_counter()

    def __enter__(self) -> "Progress":
        if self.on:
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)

    def text(self) -> str:
        r = self.run
        what, since, planned = r.stage
        now = time.perf_counter()
        kp = r.c.position_deg_per_rad
        stage = f"{what} {now - since:.1f}" + (f"/{planned:.1f} s" if planned else " s")
        tau = r.tau[-1] if r.tau else 0.0
        return (f"identify: {stage} | angle {r.x * kp:+.1f} deg | speed {r.v:+.2f} rad/s | "
                f"torque {tau:+.3f} N·m | {now - self.t0:.1f} s of about {self.total_s:.0f} s")

    def _loop(self) -> None:
        period = PROGRESS_S[0] if self.redraw else PROGRESS_S[1]
        try:
            while not self._stop.wait(period):
                self.stream.write(CLEAR + self.text() if self.redraw else self.text() + "\n")
                self.stream.flush()
            if self.redraw:
                self.stream.write(CLEAR)
                self.stream.flush()
        except (OSError, ValueError):           # stderr gone: nothing left to show
            pass


def identify(m, c, lim: Limits, args) -> dict:
    run = Run(m, c, lim, args.period_s)
    with Progress(run, args.progress, PROBE_S + args.duration_s + 1.0):
        return _identify(run, m, c, lim, args)


def _identify(run: Run, m, c, lim: Limits, args) -> dict:
    run.enter("enable", 0.0)
    m.enable()
    fb = m.read()
    run.x0 = fb.position * run.k
    try:
        p = ident.RelayParams(lim.torque_nm, ANGLE_MARGIN * lim.angle_rad,
                              SPEED_MARGIN * lim.speed_rad_s)
        run.enter("probe ramp", PROBE_S)
        first = run.ramp(PROBE_S, PROBE_SPEED * p.speed_rad_s, 0.5 * p.angle_rad)
        last = len(run.t_cmd)
        run.enter("braking", 0.0)
        run.brake(max(abs(run.tau[-1]), 1e-3))
        t_cmd, tau, t, _, v = run.arrays(first, last)
        probe = ident.probe_estimate(t_cmd, tau, t, v, PROBE_MOVING * p.speed_rad_s)
        main = ident.main_pass(probe, p, ACCEL_TIME_S, lim.torque_nm)
        run.enter("main pass", args.duration_s)
        first = run.relay(main, args.duration_s)
        run.enter("braking", 0.0)
        run.brake(main.torque_nm)
        run.enter("fitting", 0.0)
        res = ident.fit(*run.arrays(first), window_s=args.window_s)
        _check_against_probe(res, probe)
        delay = _cycle_s(m)
    finally:
        try:
            run.brake(abs(run.tau[-1]) if run.tau else 0.0, 0.5)
        except ActuatorError:
            pass
        m.disable()
    return {"inertia_kg_m2": res.inertia_kg_m2, "damping_nm_s_rad": res.damping_nm_s_rad,
            "coulomb_nm": res.coulomb_nm, "fit_rms": res.fit_rms_nm, "windows": res.windows,
            "reply_delay_ms": delay * 1e3, "main_torque_nm": [main.offset_nm, main.torque_nm],
            "probe": {"inertia_kg_m2": probe.inertia_kg_m2, "breakaway_nm": probe.breakaway_nm},
            "peak_angle_deg": run.peak_angle * c.position_deg_per_rad,
            "peak_speed_rad_s": run.peak_speed, "peak_torque_nm": run.peak_torque,
            "bounds": {"max_angle_deg": lim.angle_rad * c.position_deg_per_rad,
                       "max_speed_rad_s": lim.speed_rad_s, "torque_nm": lim.torque_nm}}


PROBE_AGREEMENT = 4.0       # the fit's inertia within this factor of the probe's rough one


def _check_against_probe(res, probe) -> None:
    """A fit whose inertia is far from the probe's rough one fitted a stalled run's windows,
    not the joint (gains derived from it would be wrong by that factor): no fit."""
    jp = probe.inertia_kg_m2
    if jp > 0 and not jp / PROBE_AGREEMENT <= res.inertia_kg_m2 <= jp * PROBE_AGREEMENT:
        raise ValueError(f"the fitted inertia {res.inertia_kg_m2:.3g} kg·m² is not within "
                         f"{PROBE_AGREEMENT:g}× of the probe's {jp:.3g}; run it again, on a "
                         f"quieter host")


def _cycle_s(m) -> float:
    """The median command → reply time (MIT; NaN for ODrive's cyclic estimates)."""
    if not getattr(m, "replies_answer_commands", False):
        return math.nan
    p50 = m.status().get("cycle_us", {}).get("p50_us", math.nan)
    return p50 * 1e-6


def fragment(rep: dict, c, label: str) -> str:
    """The identified model as a config fragment: [identified] in SI and the switch that derives
    the nominal model and the gains from it (common.control.derive)."""
    kt, kp = c.torque_nm_per_unit, c.position_deg_per_rad
    j, b, f = rep["inertia_kg_m2"], max(rep["damping_nm_s_rad"], 0.0), max(rep["coulomb_nm"], 0.0)
    return "\n".join([
        f"# teleop can identify, {label}: fit RMS {rep['fit_rms']:.3g} N·m over "
        f"{rep['windows']} windows (reply delay {rep['reply_delay_ms']:.2f} ms)",
        f"# in the paper's units with torque_nm_per_unit = {kt:g}, position_deg_per_rad = {kp:.6g}: "
        f"M = {j / (kt * kp):.6g}, B = {b / (kt * kp):.6g}, F_c = {f / kt:.6g}",
        "[identified]",
        f"inertia_kg_m2 = {j:.6g}",
        f"damping_nm_s_rad = {b:.6g}",
        f"coulomb_nm = {f:.6g}",
        "",
        "# the nominal model and the gains from the identified model (docs/real-motors.md)",
        "[gains]",
        'derive = "identified"',
    ]) + "\n"


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    proto = protocol_of(args, cfg)
    c = cfg.can
    lim = Limits(args, c)
    raise_on_sigterm()
    got = None if args.skip_registers else protocols.get(proto).check_registers(cfg)
    if got is not None:
        # ranges that differ from the drive's scale every torque and position: nothing to fit
        _, problems, _ = got
        if problems:
            msg = f"identify: not started: {problems[0]}"
            print(json.dumps({"ok": False, "error": msg, "problems": problems}) if args.json
                  else "\n".join([msg, *problems[1:]]))
            return 1
    spec = protocols.get(proto)
    confirm_motion(args, f"identify will move {motor_text(spec, c)}: torque up to "
                         f"{lim.torque_nm:g} N·m, within {args.max_angle_deg:g} deg of where it "
                         f"is and below {lim.speed_rad_s:g} rad/s, for about "
                         f"{PROBE_S + args.duration_s + 1.0:.0f} s")
    with open_actuator(proto, cfg, "identify") as m:
        try:
            rep = identify(m, c, lim, args)
        except ActuatorError as err:
            if os.environ.get("TELEOP_IDENTIFY_DEBUG"):
                raise
            msg = f"identify stopped, motor disabled: {err}"
            print(json.dumps({"ok": False, "error": msg}) if args.json else msg)
            return 1
        except ValueError as err:           # too little motion to fit
            msg = f"identify: no fit ({err}); the motor was disabled"
            print(json.dumps({"ok": False, "error": msg}) if args.json else msg)
            return 1
        label = m.label
    rep["ok"] = True
    frag = fragment(rep, c, label)
    if args.write:
        try:
            Path(args.write).write_text(frag)
        except OSError as err:
            raise ConfigError(f"--write {args.write!r}: cannot write it: {err.strerror}") from err
        rep["written"] = str(args.write)
    if args.json:
        print(json.dumps(rep))
    else:
        print(frag, end="")
        if args.write:
            print(f"# written to {args.write}")
    return 0
