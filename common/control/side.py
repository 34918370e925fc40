"""One side's whole control step, pure: estimator, coupling, supervisor, saturation.

``side_step(p, state, x1, x2, remote, remote_age_s, missed) -> (state, SideOutput)`` is what a
process runs every tick, in the spec's step order: the estimator output from its state at n
(first run over any deadlines the loop missed, `catch_up`), the half of the law (through the
configured delay mode) blended with the side's safe behaviour by the coupling gain,
saturation, and the estimator update with the *applied* command. The returned output holds the
packet to send and everything the log needs.

The supervisor, also pure, decides how much the side couples:

- ``WAITING``: the other side has not been heard yet; behave as in safe mode;
- ``RAMP``: fresh remote data; the coupling gain rises linearly from where it is to 1 over
  ``ramp_s``;
- ``COUPLED``: the paper's law (or the configured delay mode) alone;
- ``SAFE``: the newest remote state is older than ``timeout_s``: master, force channel off and
  local damping; slave, hold the position it had with damping. Fresh data leads back to RAMP.

A transition is reported in ``SideOutput.event`` (a code of `EVENTS`), for the shell to log.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

from common.control.coupling import CouplingParams, ModeSpec, coupling_params, make_mode, resolve_mode
from common.packet import Packet
from common.config import Config
from common.control.estimators import EstimatorOutput, EstimatorParams, EstimatorSpec, estimator_params, make_estimator
from common.control.law import saturate

WAITING, RAMP, COUPLED, SAFE = 0, 1, 2, 3
PHASES = ("waiting", "ramp", "coupled", "safe")
NO_EVENT = 0
EVENTS = {1: "peer heard: coupling ramps in", 2: "coupled", 3: "link lost: safe mode",
          4: "link back: coupling ramps in"}


@dataclass(frozen=True)
class SideParams:
    role: str                    # "master" or "slave"
    est: EstimatorSpec
    ep: EstimatorParams
    mode: ModeSpec
    cp: CouplingParams
    u_max: float
    dt: float
    timeout_s: float
    ramp_s: float
    safe_damping: float          # force per deg/s
    hold_stiffness: float        # slave: force per deg toward the held position


def side_params(cfg: Config, role: str, dt: float | None = None) -> SideParams:
    r = cfg.runtime
    dt = cfg.runtime.period_s if dt is None else dt
    return SideParams(
        role=role, est=make_estimator(cfg.estimator.kind), ep=estimator_params(cfg),
        mode=make_mode(resolve_mode(cfg, networked=True)), cp=coupling_params(cfg, dt),
        u_max=cfg.bilateral.u_max, dt=dt, timeout_s=link_timeout_s(cfg, role),
        ramp_s=r.ramp_s, safe_damping=r.safe_damping, hold_stiffness=r.hold_stiffness)


def link_timeout_s(cfg: Config, role: str) -> float:
    """How old the remote state may be before safe mode: `link.timeout_ms` beyond the delay
    injected on the direction this side receives (an emulated 50 ms link is not a lost one)."""
    ch = cfg.link.s2m if role == "master" else cfg.link.m2s
    return (cfg.link.timeout_ms + ch.delay_ms + ch.jitter_ms) * 1e-3


class SideState(NamedTuple):
    est: Any
    coupling: Any
    phase: int
    gain: float
    hold_x: float
    last: tuple = ()          # (x1, x2, u) of the previous step, for `catch_up`


MAX_CATCH_UP = 100            # most missed samples the estimator is run over (100 ms at 1 kHz)


def catch_up(p: SideParams, est: Any, last: tuple, x1: float, x2: float, missed: int) -> Any:
    """The estimator over `missed` samples the loop skipped since `last`: the plant kept the
    last command on meanwhile (a motor does; `sim.actuator` does), so the estimator is run
    over those samples with that command and measurements interpolated between the previous
    one and this one. Without it the estimator integrates one period while the plant moved
    for several, and the sliding variable jumps (measured between two processes: σ up to 3 in
    contact against 0.03 in the simulator, exciting a ~10 Hz contact oscillation)."""
    x1p, x2p, u = last
    m = min(missed, MAX_CATCH_UP)
    for j in range(1, m + 1):
        f = j / (m + 1)
        xi1, xi2 = x1p + f * (x1 - x1p), x2p + f * (x2 - x2p)
        o = p.est.output(p.ep, est, xi1, xi2)
        est = p.est.update(p.ep, est, o, xi1, xi2, u, p.dt)
    return est


class SideOutput(NamedTuple):
    u: float                  # applied (saturated) command
    u_raw: float              # before saturation
    packet: Packet            # what to send for this sample
    est: EstimatorOutput
    diag: tuple               # the coupling mode's (energy_in, energy_out, dissipated)
    event: int


def side_init(p: SideParams, x1: float, x2: float) -> SideState:
    return SideState(est=p.est.init(p.ep, x1, x2), coupling=p.mode.init(p.cp, x1),
                     phase=WAITING, gain=0.0, hold_x=x1)


def supervise(p: SideParams, phase: int, gain: float, fresh: bool) -> tuple[int, float, int]:
    """(phase, gain, event) of this tick from the previous phase and whether data is fresh."""
    if phase in (WAITING, SAFE):
        if not fresh:
            return phase, 0.0, NO_EVENT
        event = 1 if phase == WAITING else 4
        phase, gain = RAMP, 0.0
    elif not fresh:
        return SAFE, 0.0, 3
    else:
        event = NO_EVENT
    if phase == RAMP:
        gain = min(1.0, gain + (p.dt / p.ramp_s if p.ramp_s > 0 else 1.0))
        if gain >= 1.0:
            return COUPLED, 1.0, 2 if event == NO_EVENT else event
    return phase, gain, event


def peer_restarted(p: SideParams, s: SideState, x1: float) -> SideState:
    """The state once the other side is a new process: the coupling state built with the old
    one is void, so the side behaves safely (holding where it is) until fresh data from the new
    process ramps the coupling in again, as at start."""
    if s.phase in (WAITING, SAFE):
        return s._replace(coupling=p.mode.init(p.cp, x1), gain=0.0)
    return s._replace(coupling=p.mode.init(p.cp, x1), phase=SAFE, gain=0.0, hold_x=x1)


def safe_command(p: SideParams, x1: float, x2: float, hold_x: float) -> float:
    if p.role == "master":
        return -p.safe_damping * x2
    return p.hold_stiffness * (hold_x - x1) - p.safe_damping * x2


def side_step(p: SideParams, s: SideState, x1: float, x2: float, remote: Packet | None,
              remote_age_s: float | None, missed: int = 0) -> tuple[SideState, SideOutput]:
    """One tick; `missed`: loop deadlines skipped since the previous step (see `catch_up`)."""
    est0 = catch_up(p, s.est, s.last, x1, x2, missed) if missed > 0 and s.last else s.est
    o = p.est.output(p.ep, est0, x1, x2)
    a0, a1, a2 = p.mode.aux(p.cp, p.role, s.coupling)
    packet = Packet(x1, x2, o.u_f, a0, a1, a2)
    fresh = remote is not None and remote_age_s is not None and remote_age_s <= p.timeout_s
    phase, gain, event = supervise(p, s.phase, s.gain, fresh)
    hold_x = s.hold_x if phase in (WAITING, SAFE) and s.phase in (WAITING, SAFE) else x1
    coupling = s.coupling
    diag: tuple = (0.0, 0.0, 0.0)
    if remote is not None:
        # the mode runs on every tick with remote data, so its own state (sample counter and
        # echo for delay measurement, energies, history) stays current in ramp and safe mode too
        coupling, u_c, diag = p.mode.command(p.cp, p.role, s.coupling, packet, remote, 1.0, p.dt)
    if gain >= 1.0:
        u_raw = u_c
    elif gain > 0.0:
        u_raw = gain * u_c + (1.0 - gain) * safe_command(p, x1, x2, hold_x)
    else:
        u_raw = safe_command(p, x1, x2, hold_x)
    u = saturate(u_raw, p.u_max)
    est = p.est.update(p.ep, est0, o, x1, x2, u, p.dt)
    return (SideState(est, coupling, phase, gain, hold_x, (x1, x2, u)),
            SideOutput(u, u_raw, packet, o, diag, event))
