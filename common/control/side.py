"""One side's whole control step, pure: estimator, coupling, supervisor, saturation.

``side_step(p, state, x1, x2, remote, remote_age_s, missed) -> (state, SideOutput)`` is what a
process runs every tick, in the spec's step order: the estimator output from its state at n
(first run over any deadlines the loop missed, `catch_up`), the side's half of the law (through
the configured delay mode) blended with its safe behaviour by the coupling gain, saturation, and
the estimator update with the *applied* command. The returned output holds the packet to send
and everything the log needs.

It is two stages, because every field of the packet of sample n is known before the remote
packet is read: `side_output` (estimator output and the packet to send) and `side_command` (the
rest, given the remote packet). The processes and the replay call `side_step`, their
composition; the batch simulator calls the two stages, so that at zero delay each side uses the
other's packet of the same sample, as in the paper's single-computer experiment.

What makes the side a master or a slave is the `Role` it is handed (`p.role`): its half of the
law, its safe behaviour and its end of the asymmetric delay modes.

The supervisor, also pure, decides how much the side couples:

- ``WAITING``: the other side has not been heard yet; behave as in safe mode;
- ``RAMP``: fresh remote data; the coupling gain rises linearly from where it is to 1 over
  ``ramp_s``;
- ``COUPLED``: the paper's law (or the configured delay mode) alone;
- ``SAFE``: the newest remote state is older than ``timeout_s``: master, force channel off and
  local damping; slave, hold the position it had with damping. Fresh data leads back to RAMP.

A transition is reported in ``SideOutput.event`` (an `Event`), for the shell to log.

Where the compiled core covers a side's configuration (`compiled_side`: any estimator, delay
mode and state estimate, any number of joints, a coupled arm's modelled load) `side_params` hands the
step to it (`SideParams.core`), and `side_init`, `side_step` and `peer_restarted` run the
crate's (`common/core/src/side.rs`), whose state is an immutable `common._core.SideState`.
A coupled arm's modelled load is Pinocchio's (`load.py`): `side_load` evaluates it before the
crate's step, at the state the step lives on, and the step takes it as an input.
This is the one place that chooses. Every configuration of the tables runs in the crate; the
Python step below runs only with `compile=False`, as the reference tests/test_core_side.py
compares the crate with.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, NamedTuple

import numpy as np

from common import _core
from common.config import ESTIMATOR_KINDS, Config, joint_configs
from common.control.coupling import (MODES, CouplingParams, ModeSpec, coupling_params, make_mode,
                                     resolve_mode, stack_coupling_params)
from common.control.delay_modes import history_size
from common.control.load import LoadParams, load_params, modelled_load
from common.control.stack import stack
from common.control.estimators import (ESTIMATORS, EstimatorOutput, EstimatorParams, EstimatorSpec,
                                       compiled, estimator_params, make_estimator)
from common.control.law import saturate
from common.control.role import Role
from common.control.state_estimate import (STATE_ESTIMATE_KINDS, StateEstimateParams, StateEstimateSpec,
                                           make_state_estimate, state_estimate_params)
from common.packet import Packet


class Phase(IntEnum):
    WAITING = 0
    RAMP = 1
    COUPLED = 2
    SAFE = 3


WAITING, RAMP, COUPLED, SAFE = Phase.WAITING, Phase.RAMP, Phase.COUPLED, Phase.SAFE
PHASES = tuple(ph.name.lower() for ph in Phase)      # log names, by value


class Event(IntEnum):
    NONE = 0
    PEER_HEARD = 1
    COUPLED = 2
    LINK_LOST = 3
    LINK_BACK = 4


NO_EVENT = Event.NONE
EVENTS = {Event.PEER_HEARD: "peer heard: coupling ramps in", Event.COUPLED: "coupled",
          Event.LINK_LOST: "link lost: safe mode", Event.LINK_BACK: "link back: coupling ramps in"}


@dataclass(frozen=True)
class SideParams:
    role: Role
    est: EstimatorSpec
    ep: EstimatorParams
    mode: ModeSpec
    cp: CouplingParams
    u_max: Any
    dt: float
    timeout_s: float
    ramp_s: float
    safe_damping: Any            # force per deg/s
    hold_stiffness: Any          # slave: force per deg toward the held position
    se: StateEstimateSpec | None = None      # the (x1, x2) the step lives on (state_estimate.py)
    sp: StateEstimateParams | None = None
    se_to_law: bool = True       # False: the estimate feeds the estimator only; law and packet
                                 # keep the measurement (`measurement.estimate_feeds`)
    load: LoadParams | None = None           # the arm's modelled load (load.py); None: none
    load_inertial: str = "none"              # "interval": the load holds the arm's dynamics too
    joints: int = 1
    se_force_fed: bool = False               # study only: the estimate driven by u + u_f/k
                                             # (`sim.studies.estimate_floor`; the crate's step)
    compile: bool = True                     # False: the Python step (tests' reference only)
    # the crate's step for these parameters (`compiled_side`), or None; made with them, so a
    # `dataclasses.replace` never keeps a stale one
    core: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "core", compiled_side(self) if self.compile else None)


def side_params(cfg: Config, role: Role, dt: float | None = None) -> SideParams:
    """A side's parameters. An arm's (`joints` > 1) are its joints' (`joint_configs`) stacked:
    where the joints agree a field stays one scalar, where they differ it is an array over the
    joints, so the one step runs over all of them at once."""
    r = cfg.runtime
    dt = cfg.runtime.period_s if dt is None else dt
    jcs = joint_configs(cfg)
    if len(jcs) == 1 and cfg.joints == 1:
        ep, cp, sp = estimator_params(cfg), coupling_params(cfg, dt), state_estimate_params(cfg, dt)
        u_max = cfg.bilateral.u_max
    else:
        ep = stack([estimator_params(j) for j in jcs])
        cps = [coupling_params(j, dt) for j in jcs]
        law = stack([c.law for c in cps])
        cp = stack_coupling_params(cps, law, dt)
        sp = stack([state_estimate_params(j, dt) for j in jcs])
        u_max = law.u_max
    arm = _arm_load(cfg)
    return SideParams(
        role=role, est=make_estimator(cfg.estimator.kind), ep=ep,
        mode=make_mode(resolve_mode(cfg, networked=True)), cp=cp,
        u_max=arm.pop("u_max", u_max), dt=dt, timeout_s=link_timeout_s(cfg, role),
        ramp_s=r.ramp_s, safe_damping=r.safe_damping, hold_stiffness=r.hold_stiffness,
        se=make_state_estimate(cfg.measurement.state_estimate), sp=sp, joints=cfg.joints,
        se_to_law=cfg.measurement.estimate_feeds == "all", **arm)


def compiled_side(p: SideParams) -> Any:
    """The crate's step for a side of these parameters, or None where the crate does not
    cover them (a role, estimator, mode or state estimate not of the tables)."""
    if (ESTIMATORS.get(p.est.name) is not p.est
            or MODES.get(p.mode.name) is not p.mode
            or (p.se is not None and STATE_ESTIMATE_KINDS.get(p.se.name) is not p.se)
            or p.role.name not in ("master", "slave")):
        return None
    sp = p.sp if p.sp is not None else StateEstimateParams()
    c = p.cp
    law = c.law
    gains = (law.kp, law.kd, law.force_coeff, c.assumed_delay_ms, c.wave_impedance,
             c.predict_cutoff_factor, c.predict_velocity_delay_s, c.delay_smoothing_s,
             c.matched_master_cutoff_factor, c.matched_slave_cutoff_factor, c.matched_env_stiffness,
             c.matched_damping_max, c.matched_contact_force)
    return _core.Side(p.role.name, ESTIMATOR_KINDS.index(p.est.name), compiled(p.ep), p.mode.name,
                      gains, history_size(c), p.se.name if p.se is not None else "measured",
                      (sp.a22, sp.a23, sp.b2, sp.l1, sp.l2, sp.l3, sp.accel_bound), p.se_to_law,
                      p.u_max, p.safe_damping, p.hold_stiffness, p.dt,
                      p.timeout_s, p.ramp_s, p.joints, p.joints == 1, se_force_fed=p.se_force_fed,
                      load=p.load is not None, load_interval=p.load_inertial == "interval")


# a call into the crate with no work in it (common/core/src/floor.rs): what crossing the Python
# edge costs, the floor of `teleop bench side` beside the step's own call
floor_call = _core.floor_call


def _arm_load(cfg: Config) -> dict:
    """The coupled arm's fields of a side's parameters: its modelled load, and as command
    saturation each joint's motor effort limit in force units (the arm's weight alone exceeds
    the single joint's `bilateral.u_max`). None for independent joints."""
    lp = load_params(cfg)
    if lp is None:
        return {}
    return {"load": lp, "u_max": lp.units.to_units(lp.arm.effort_nm),
            "load_inertial": "interval" if cfg.arm.load_model == "dynamics" else "none"}


def link_timeout_s(cfg: Config, role: Role) -> float:
    """How old the remote state may be before safe mode: `link.timeout_ms` beyond the delay
    injected on the direction this side receives (an emulated 50 ms link is not a lost one)."""
    ch = getattr(cfg.link, role.receives)
    return (cfg.link.timeout_ms + ch.delay_ms + ch.jitter_ms) * 1e-3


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


def catch_up(p: SideParams, est: Any, last: tuple, x1: float, x2: float, missed: int) -> Any:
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


class SideOutput(NamedTuple):
    u: float                  # applied (saturated) command
    u_raw: float              # before saturation
    packet: Packet            # what to send for this sample
    est: EstimatorOutput
    diag: tuple               # the coupling mode's (energy_in, energy_out, dissipated)
    event: int


def side_init(p: SideParams, x1: Any, x2: Any, phase: Phase = WAITING) -> SideState:
    """The state before the first tick; `phase` COUPLED (gain 1) for a run that starts coupled,
    as the simulator's does."""
    if p.core is not None:
        return p.core.init(x1, x2, int(phase))
    obs = p.se.init(p.sp, x1, x2) if p.se is not None else ()
    return SideState(est=p.est.init(p.ep, x1, x2), coupling=p.mode.init(p.cp, x1),
                     phase=phase, gain=1.0 if phase == COUPLED else 0.0, hold_x=x1, obs=obs)


def supervise(p: SideParams, phase: int, gain: float, fresh: bool) -> tuple[int, float, int]:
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


def peer_restarted(p: SideParams, s: SideState, x1: Any) -> SideState:
    """The state once the other side is a new process: the coupling state built with the old
    one is void, so the side behaves safely (holding where it is) until fresh data from the new
    process ramps the coupling in again, as at start."""
    if p.core is not None:
        return p.core.restarted(s, x1)
    if s.phase in (WAITING, SAFE):
        return s._replace(coupling=p.mode.init(p.cp, x1), gain=0.0)
    return s._replace(coupling=p.mode.init(p.cp, x1), phase=SAFE, gain=0.0, hold_x=x1)


def side_output(p: SideParams, s: SideState, x1: Any, x2: Any, missed: int = 0) -> Outgoing:
    """Stage one: the state the step lives on (the measured one through the configured state
    estimate, driven by the command applied over the last period), the estimator output of
    sample n and the packet to send."""
    obs = s.obs
    y1, y2 = x1, x2
    if p.se is not None:
        obs, x1, x2 = p.se.step(p.sp, s.obs, x1, x2, s.last[2] if s.last else 0.0, p.dt)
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
    a0, a1, a2 = p.mode.aux(p.cp, p.role, s.coupling)
    if p.se_to_law:
        return Outgoing(est0, o, Packet(x1, x2, o.u_f, a0, a1, a2), obs, (), load)
    return Outgoing(est0, o, Packet(y1, y2, o.u_f, a0, a1, a2), obs, (x1, x2), load)


def side_command(p: SideParams, s: SideState, sent: Outgoing, remote: Packet | None,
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
        coupling, u_c, diag = p.mode.command(p.cp, p.role, s.coupling, packet, remote, 1.0, p.dt)
    if gain >= 1.0:
        u_raw = u_c
    elif gain > 0.0:
        u_raw = gain * u_c + (1.0 - gain) * p.role.safe(p, x1, x2, hold_x)
    else:
        u_raw = p.role.safe(p, x1, x2, hold_x)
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


def side_step(p: SideParams, s: SideState, x1: Any, x2: Any, remote: Packet | None,
              remote_age_s: float | None, missed: int = 0, load: dict | None = None
              ) -> tuple[SideState, SideOutput]:
    """One tick; `missed`: loop deadlines skipped since the previous step (see `catch_up`);
    `load`: this sample's `side_load`, where the caller has it already (else made here)."""
    if p.core is not None:
        return _compiled_step(p, s, x1, x2, remote, remote_age_s, missed, load)
    return side_command(p, s, side_output(p, s, x1, x2, missed), remote, remote_age_s)


def side_load(p: SideParams, s: Any, x1: Any, x2: Any) -> dict:
    """A coupled arm's modelled load for the crate's step of this sample ({} without one):
    `load` at the (x1, x2) the step lives on (the state estimate's, `Side.estimate`); for the
    interval model also `redo`, at the last sample's (x1, x2) with the acceleration over the
    interval since, for the re-run of the last step (side_output's)."""
    if p.load is None:
        return {}
    xe1, xe2 = p.core.estimate(s, x1, x2)
    kw = {"load": np.asarray(modelled_load(p.load, xe1, xe2), dtype=float).reshape(-1)}
    last = s.last
    if p.load_inertial == "interval" and last:
        kw["redo"] = np.asarray(modelled_load(p.load, last[0], last[1], (xe2 - last[1]) / p.dt),
                                dtype=float).reshape(-1)
    return kw


def side_packet(p: SideParams, s: Any, x1: Any, x2: Any, load: dict) -> Packet:
    """The crate's stage one alone: the packet this sample's `side_step` will send, for a
    caller exchanging both sides' packets of one sample first (the coupled arm's simulation)."""
    return Packet(*p.core.packet(s, x1, x2, 0, **load))


_new = tuple.__new__


def _compiled_step(p: SideParams, s: Any, x1: Any, x2: Any, remote: Packet | None,
                   remote_age_s: float | None, missed: int, load: dict | None) -> tuple[Any, SideOutput]:
    """`side_step` by the crate: its rows as the output's types (one joint: floats)."""
    if p.load is None:
        s, t = p.core.step(s, x1, x2, remote, remote_age_s, missed)
    else:
        kw = side_load(p, s, x1, x2) if load is None else load
        s, t = p.core.step(s, x1, x2, remote, remote_age_s, missed, **kw)
    if p.joints == 1:
        return s, _new(SideOutput, (t[0], t[1], _new(Packet, t[2:8]), _new(EstimatorOutput, t[8:17]),
                                    t[17:20], t[20]))
    rows, event = t
    r = list(rows)      # the (20, n) array's rows, made in one C loop (a view each)
    return s, _new(SideOutput, (r[0], r[1], _new(Packet, r[2:8]), _new(EstimatorOutput, r[8:17]),
                                tuple(r[17:20]), event))
