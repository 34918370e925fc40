"""One side's whole control step, pure: estimator, coupling, supervisor, saturation, as the
crate computes it (`common/core/src/side.rs`, each role's own half in `master.rs` and `slave.rs`).

``side_step(p, state, x1, x2, remote, remote_age_s, missed) -> (state, SideOutput)`` is what a
process runs every tick, in the spec's step order: the estimator output from its state at n
(first run over any deadlines the loop missed, the catch-up), the side's half of the law
(through the configured delay mode) blended with its safe behaviour by the coupling gain,
saturation, and the estimator update with the *applied* command. The returned output holds the
packet to send and everything the log needs; the state is the crate's immutable
`common._core.SideState`.

What makes the side a master or a slave is the `Role` it is handed (`p.role`, by its name).
The supervisor inside the step decides how much the side couples (`Phase`): ``WAITING`` (the
other side not heard yet: safe behaviour), ``RAMP`` (the coupling gain rises to 1 over
``ramp_s``), ``COUPLED``, ``SAFE`` (the newest remote state older than ``timeout_s``: master,
force channel off and local damping; slave, hold the position it had with damping). A
transition is reported in ``SideOutput.event`` (an `Event`), for the shell to log.

This module turns a configuration into the crate's parameters (`side_params`, `SideParams.core`)
and the crate's rows into the output's types. A coupled arm's modelled load is Pinocchio's
(`load.py`): `side_load` evaluates it before the crate's step, at the state the step lives on,
and the step takes it as an input.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, NamedTuple

import numpy as np

from common import _core
from common.config import ESTIMATOR_KINDS, Config, joint_configs
from common.control.coupling import (MODES, CouplingParams, ModeSpec, coupling_params, history_size,
                                     make_mode, resolve_mode, stack_coupling_params)
from common.control.load import LoadParams, load_params, modelled_load
from common.control.stack import stack
from common.control.estimators import (ESTIMATORS, EstimatorOutput, EstimatorParams, EstimatorSpec,
                                       compiled, estimator_params, make_estimator)
from common.control.role import Role
from common.control.state_estimate import (STATE_ESTIMATE_KINDS, StateEstimateParams, StateEstimateSpec,
                                           make_state_estimate, state_estimate_params)
from common.errors import ConfigError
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
    # the crate's step for these parameters (`compiled_side`); made with them, so a
    # `dataclasses.replace` never keeps a stale one
    core: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "core", compiled_side(self))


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
    """The crate's step for a side of these parameters; an estimator, delay mode, state estimate
    or role not of the tables is refused, naming it."""
    for what, name, table in (("estimator.kind", p.est.name, ESTIMATORS),
                              ("bilateral.delay_mode", p.mode.name, MODES),
                              ("measurement.state_estimate", p.se.name if p.se else "measured",
                               STATE_ESTIMATE_KINDS),
                              ("role", p.role.name, ("master", "slave"))):
        if name not in table:
            raise ConfigError(f"{what} {name!r} is not one of {', '.join(table)}")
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


SideState = _core.SideState    # immutable: each step makes a new one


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
    return p.core.init(x1, x2, int(phase))


def peer_restarted(p: SideParams, s: SideState, x1: Any) -> SideState:
    """The state once the other side is a new process: the coupling state built with the old
    one is void, so the side behaves safely (holding where it is) until fresh data from the new
    process ramps the coupling in again, as at start."""
    return p.core.restarted(s, x1)


def side_step(p: SideParams, s: SideState, x1: Any, x2: Any, remote: Packet | None,
              remote_age_s: float | None, missed: int = 0, load: dict | None = None
              ) -> tuple[SideState, SideOutput]:
    """One tick; `missed`: loop deadlines skipped since the previous step (the estimator is run
    over them with the held command and interpolated measurements, at most 100); `load`: this
    sample's `side_load`, where the caller has it already (else made here)."""
    return _compiled_step(p, s, x1, x2, remote, remote_age_s, missed, load)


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
