"""The oracle of a side's whole step (the crate's `common/core/src/side.rs`), in the spec's step
order: the estimator output from its state at n (first run over any deadlines the loop missed,
`catch_up`), the role's half through the delay mode blended with its safe behaviour by the
supervisor's coupling gain, saturation, and the estimator update with the *applied* command; a
coupled arm's modelled load (Pinocchio's, `common.control.load`) subtracted at the estimator's
input and fed forward. In two stages, `side_output` (the packet of sample n) and `side_command`.

It takes the product's `SideParams` and runs its own Python pieces by their names: the role's
(`oracles.roles`), the delay mode's (`oracles.delay_modes`), the state estimate's
(`oracles.state_estimate`); the estimators are the product's (the crate's, checked against the
spec's equations in tests/test_core_estimators.py).
"""

from __future__ import annotations

from typing import Any, NamedTuple

from common.control.estimators import EstimatorOutput
from common.control.load import modelled_load
from common.control.side import COUPLED, RAMP, SAFE, WAITING, Event, Phase, SideOutput
from common.packet import Packet
from oracles.delay_modes import MODES
from oracles.roles import ROLES, saturate
from oracles.state_estimate import KINDS

NO_EVENT = Event.NONE


def _role(p: Any) -> Any:
    return ROLES[p.role.name]


def _mode(p: Any) -> Any:
    return MODES[p.mode.name]


def _se(p: Any) -> Any:
    return KINDS[p.se.name]


class SideState(NamedTuple):
    est: Any
    coupling: Any
    phase: int
    gain: float
    hold_x: float
    last: tuple = ()          # (x1, x2, u) of the previous step, for `catch_up`
    obs: Any = ()             # the state estimate's own state
    prev: tuple = ()          # (estimator state, output) the last step started from, for the
                              # re-run over its interval (`SideParams.load_inertial`)


MAX_CATCH_UP = 100            # most missed samples the estimator is run over (100 ms at 1 kHz)


def catch_up(p: Any, est: Any, last: tuple, x1: float, x2: float, missed: int) -> Any:
    """The estimator over `missed` samples the loop skipped since `last`: the plant kept the
    last command on meanwhile (a motor does; `sim.batch.actuator` does), so the estimator is run
    over those samples with that command and measurements interpolated between the previous
    one and this one. Without it the estimator integrates one period while the plant moved
    for several, and the sliding variable jumps, which excites the contact (docs/design.md)."""
    x1p, x2p, u = last
    m = min(missed, MAX_CATCH_UP)
    for j in range(1, m + 1):
        f = j / (m + 1)
        xi1, xi2 = x1p + f * (x1 - x1p), x2p + f * (x2 - x2p)
        o = p.est.output(p.ep, est, xi1, xi2)
        ui = u if p.load is None else u - modelled_load(p.load, xi1, xi2) / p.ep.force_coeff
        est = p.est.update(p.ep, est, o, xi1, xi2, ui, p.dt)
    return est


def side_init(p: Any, x1: Any, x2: Any, phase: Phase = WAITING) -> SideState:
    """The state before the first tick; `phase` COUPLED (gain 1) for a run that starts coupled,
    as the simulator's does."""
    obs = _se(p)[0](p.sp, x1, x2) if p.se is not None else ()
    return SideState(est=p.est.init(p.ep, x1, x2), coupling=_mode(p).init(p.cp, x1),
                     phase=phase, gain=1.0 if phase == COUPLED else 0.0, hold_x=x1, obs=obs)


def supervise(p: Any, phase: int, gain: float, fresh: bool) -> tuple[int, float, int]:
    """(phase, gain, event) of this tick from the previous phase and whether data is fresh."""
    if phase in (WAITING, SAFE):
        if not fresh:
            return phase, 0.0, NO_EVENT
        event = Event.PEER_HEARD if phase == WAITING else Event.LINK_BACK
        phase, gain = RAMP, 0.0
    elif not fresh:
        return SAFE, 0.0, Event.LINK_LOST
    else:
        event = NO_EVENT
    if phase == RAMP:
        gain = min(1.0, gain + (p.dt / p.ramp_s if p.ramp_s > 0 else 1.0))
        if gain >= 1.0:
            return COUPLED, 1.0, Event.COUPLED if event == NO_EVENT else event
    return phase, gain, event


class Outgoing(NamedTuple):
    """What `side_output` knows of sample n before the remote packet is read."""
    est: Any                  # the estimator state the output is taken from (after catch-up)
    out: EstimatorOutput
    packet: Packet            # what to send for this sample (x1, x2: the state estimate's)
    obs: Any = ()             # the state estimate's state after this sample
    xe: tuple = ()            # the (x1, x2) the estimator used, when they differ from the packet's
    load: Any = 0.0           # the modelled load at this sample (force units), with `p.load`


def peer_restarted(p: Any, s: SideState, x1: Any) -> SideState:
    """The state once the other side is a new process: the coupling state built with the old
    one is void, so the side behaves safely (holding where it is) until fresh data from the new
    process ramps the coupling in again, as at start."""
    if s.phase in (WAITING, SAFE):
        return s._replace(coupling=_mode(p).init(p.cp, x1), gain=0.0)
    return s._replace(coupling=_mode(p).init(p.cp, x1), phase=SAFE, gain=0.0, hold_x=x1)


def side_output(p: Any, s: SideState, x1: Any, x2: Any, missed: int = 0) -> Outgoing:
    """Stage one: the state the step lives on (the measured one through the configured state
    estimate, driven by the command applied over the last period), the estimator output of
    sample n and the packet to send."""
    obs = s.obs
    y1, y2 = x1, x2
    if p.se is not None:
        obs, x1, x2 = _se(p)[1](p.sp, s.obs, x1, x2, s.last[2] if s.last else 0.0, p.dt)
    est = s.est
    load: Any = 0.0
    if p.load is not None:
        # the modelled load leaves at the estimator's input, so its estimate (the force
        # channel) is the contact alone: an estimate with the load added after it follows the
        # load through its bandwidth, and its lag reaches the other side (docs/coupled-arm.md)
        if p.load_inertial == "interval" and s.prev:
            # the arm's dynamics belong to the interval the acceleration was measured over:
            # the last step is re-run, from where it started, with that interval's load
            x1p, x2p, up = s.last
            redo = modelled_load(p.load, x1p, x2p, (x2 - x2p) / p.dt)
            est = p.est.update(p.ep, s.prev[0], s.prev[1], x1p, x2p,
                               up - redo / p.ep.force_coeff, p.dt)
        load = modelled_load(p.load, x1, x2)
    est0 = catch_up(p, est, s.last, x1, x2, missed) if missed > 0 and s.last else est
    o = p.est.output(p.ep, est0, x1, x2)
    a0, a1, a2 = _mode(p).aux(p.cp, _role(p), s.coupling)
    if p.se_to_law:
        return Outgoing(est0, o, Packet(x1, x2, o.u_f, a0, a1, a2), obs, (), load)
    return Outgoing(est0, o, Packet(y1, y2, o.u_f, a0, a1, a2), obs, (x1, x2), load)


def side_command(p: Any, s: SideState, sent: Outgoing, remote: Packet | None,
                 remote_age_s: float | None) -> tuple[SideState, SideOutput]:
    """Stage two: supervisor, the role's half through the delay mode, saturation, estimator
    update with the applied command."""
    packet = sent.packet
    x1, x2 = packet.x1, packet.x2
    fresh = remote is not None and remote_age_s is not None and remote_age_s <= p.timeout_s
    phase, gain, event = supervise(p, s.phase, s.gain, fresh)
    hold_x = s.hold_x if phase in (WAITING, SAFE) and s.phase in (WAITING, SAFE) else x1
    coupling = s.coupling
    diag: tuple = (0.0, 0.0, 0.0)
    if remote is not None:
        # the mode runs on every tick with remote data, so its own state (sample counter and
        # echo for delay measurement, energies, history) stays current in ramp and safe mode too
        coupling, u_c, diag = _mode(p).command(p.cp, _role(p), s.coupling, packet, remote, 1.0, p.dt)
    if gain >= 1.0:
        u_raw = u_c
    elif gain > 0.0:
        u_raw = gain * u_c + (1.0 - gain) * _role(p).safe(p, x1, x2, hold_x)
    else:
        u_raw = _role(p).safe(p, x1, x2, hold_x)
    xe1, xe2 = sent.xe if sent.xe else (x1, x2)
    if p.load is None:
        u = saturate(u_raw, p.u_max)
        est = p.est.update(p.ep, sent.est, sent.out, xe1, xe2, u, p.dt)
        prev: tuple = ()
    else:
        # gravity compensation: the modelled load fed forward, so that neither arm sags (only
        # the static part: the dynamics of a measured acceleration fed forward is positive
        # acceleration feedback); the estimator is driven by what is left for the contact
        u_raw = u_raw + sent.load / p.ep.force_coeff
        u = saturate(u_raw, p.u_max)
        est = p.est.update(p.ep, sent.est, sent.out, xe1, xe2, u - sent.load / p.ep.force_coeff,
                           p.dt)
        prev = (sent.est, sent.out)
    return (SideState(est, coupling, phase, gain, hold_x, (xe1, xe2, u), sent.obs, prev),
            SideOutput(u, u_raw, packet, sent.out, diag, event))


def side_step(p: Any, s: SideState, x1: Any, x2: Any, remote: Packet | None,
              remote_age_s: float | None, missed: int = 0) -> tuple[SideState, SideOutput]:
    """One tick; `missed`: loop deadlines skipped since the previous step (see `catch_up`)."""
    return side_command(p, s, side_output(p, s, x1, x2, missed), remote, remote_age_s)
