"""The in-process experiment runner: both sides of the teleoperator in one compiled loop.

`run_batch(configs)` simulates any number of configurations at once. Runs that share the
structural settings (estimator kind aside: measurement mode, timing, operator profile, delay
mode) are advanced together as one batch in the control core (`common/core/src/batch.rs`,
`common.control.batch`); every other key may differ from run to run.

Per control sample n, both sides of every run run the processes' own side step
(`common/core/src/side.rs`) in its two stages, so every equation has one implementation:

1. measure the true plant;
2. stage one: estimator output from its state at n, and the packet of sample n;
3. the link: each side gets the newest packet it has *received* (at zero delay, the other
   side's packet of the same sample);
4. stage two: the role's half of the law through the delay mode, saturated, held over the
   period, and the estimator update with the applied command;

then the true plant (`common/core/src/plant.rs`) is integrated over [t_n, t_{n+1}) with the
command held.

Python keeps the configuration: the parameters of each run, and the link's tables. A packet
sent at sample k is usable from sample k + ceil(d_k/dt), d_k its drawn one-way delay; a lost
packet never arrives; a side uses the newest packet it has received, so at zero delay it uses
the other side's values of the same sample (with jitter and ``link.playout = "steady"``, the
packet the processes' de-jitter buffer would pick instead, `transport.playout.playout_newest`).
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from common.config import Config, joint_configs
from common.control import batch as core
from common.control.coupling import coupling_params, make_mode, resolve_mode, stack_coupling_params
from common.control.estimators import estimator_params, make_estimator
from common.control.side import SideParams
from common.control.stack import stack
from common.control.state_estimate import make_state_estimate, state_estimate_params
from master_side.role import MASTER
from slave_side.role import SLAVE
from transport.playout import playout_newest, playout_params
from transport.channel import (delay_samples, max_lag_samples, newest_received, sample_delays_s,
                               sample_losses)

from sim.batch.metrics import HP_CUTOFF_HZ, highpass_coeffs, metrics_of_totals
from sim.batch.models import (OPERATOR_FIELDS, PLANT_FIELDS, WALL_FIELDS, measure_params,
                              operator_params, plant_params, wall_params)

TRACE_SIGNALS = core.TRACE_SIGNALS

# study only (`sim.studies.estimate_floor.force_fed_observer`): every run's state estimate is
# driven by u + u_f/k
FORCE_FED_OBSERVER = False


@dataclass
class RunResult:
    """The outcome of one simulated run."""
    config: Config
    metrics: dict[str, Any]
    traces: dict[str, np.ndarray] | None = None
    link: dict[str, Any] = field(default_factory=dict)
    joints: list[dict[str, Any]] = field(default_factory=list)   # an arm's, per joint

    @property
    def joint_metrics(self) -> list[dict[str, Any]]:
        """The metrics of each joint (one joint: `metrics`)."""
        return self.joints or [self.metrics]


def _group_key(cfg: Config) -> tuple:
    m = cfg.measurement
    return (m.mode, m.fields != "none", m.delay_samples, m.state_estimate, m.estimate_feeds,
            cfg.sim.duration_s, cfg.sim.dt_s,
            cfg.sim.integrator, cfg.sim.substeps, cfg.operator.kind, str(cfg.operator.script),
            resolve_mode(cfg, networked=False))


def _channel_tables(cfgs: list[Config], direction: str, n_steps: int, dt: float,
                    links: list[Link | None] | None = None
                    ) -> tuple[np.ndarray, list[int], int, dict[str, np.ndarray]]:
    """Newest-received table (N × columns), each run's column (runs of one link draw share
    theirs), the ring size needed, and what the draws injected. A run with a `Link` of its own
    takes that direction's table instead of drawing one."""
    cols: list[np.ndarray] = []
    of: list[int] = []
    lag = 0
    lost_frac = np.zeros(len(cfgs))
    drawn: dict[tuple, tuple[int, int, float]] = {}   # runs of one link draw alike
    for i, c in enumerate(cfgs):
        given = links[i] if links else None
        if given is not None:
            col = given.table(direction, n_steps)
            has = col >= 0                          # before a first packet, nothing is read
            lag = max(lag, int((np.arange(n_steps)[has] - col[has]).max(initial=0)))
            of.append(len(cols))
            cols.append(col)
            continue
        ch = getattr(c.link, direction)
        pp = playout_params(c)
        key = (c.link.seed, repr(ch), repr(pp))
        if key not in drawn:
            col, lag_i, frac = _draw_table(c.link.seed, direction, ch, pp, n_steps, dt)
            drawn[key] = (len(cols), lag_i, frac)
            cols.append(col)
        k, lag_i, lost_frac[i] = drawn[key]
        lag = max(lag, lag_i)
        of.append(k)
    newest = np.stack(cols, axis=1)                 # row n: what each run of a column has at n
    return newest, of, lag + 1, {"loss": lost_frac}


def _draw_table(seed: int, direction: str, ch: Any, pp: Any, n_steps: int, dt: float
                ) -> tuple[np.ndarray, int, float]:
    """One direction's newest-received column from its seeded draws, its longest lag, and the
    fraction of packets lost."""
    rng = np.random.default_rng([seed, 0 if direction == "m2s" else 1])
    d = delay_samples(sample_delays_s(rng, n_steps, ch), dt)
    lost = sample_losses(rng, n_steps, ch)
    arrival = np.arange(n_steps) + d
    if pp.steady and ch.jitter_ms > 0:
        # the processes' de-jitter buffer (with no jitter it picks the newest anyway)
        return (playout_newest(arrival, lost, n_steps, pp), max_lag_samples(ch, dt) + pp.max_extra,
                float(lost.mean()))
    return newest_received(arrival, lost, n_steps), max_lag_samples(ch, dt), float(lost.mean())


@dataclass(frozen=True)
class Link:
    """A link given instead of drawn: for each direction, the sample of the packet the receiver
    holds at each of its samples (−1: none yet). `sim.logs.metrics.measured_link` reads it from a
    pair's logs, so the simulator runs at the delays and losses the processes had."""
    m2s: np.ndarray
    s2m: np.ndarray

    def table(self, direction: str, n_steps: int) -> np.ndarray:
        """`direction`'s table over `n_steps` samples: cut, or held at its last entry past its end
        (and never a packet newer than its sample)."""
        held = np.asarray(getattr(self, direction), dtype=np.int64)[:n_steps]
        if len(held) < n_steps:
            held = np.concatenate([held, np.full(n_steps - len(held), held[-1] if len(held) else -1)])
        return np.clip(held, -1, np.arange(n_steps))


def run_batch(cfgs: list[Config], record: bool = False,
              progress: Callable[[int, int], None] | None = None,
              oracle_force: bool = False, links: list[Link | None] | None = None) -> list[RunResult]:
    """Simulate every configuration; results in the same order.

    An arm (`joints` > 1) runs as its joints, each a run of its own parameters in the same
    batch (the joint axis beside the run axis: the joints of a side are independent, and one
    message carries them all, so each sees the link's draws of its arm); its result holds one
    metrics dict per joint (`RunResult.joints`).

    ``oracle_force`` is for studies only (the delay bound of `docs/delay-modes.md`): each side
    gets the other side's force value ``u_f`` of the *same* sample whatever the link, while the
    positions, velocities and mode values still go through the delayed link. No real system can
    do this; it shows what a perfect force channel would buy.

    ``links``, one per configuration (None: drawn from its `link` settings), gives runs a link
    of their own (`Link`); an arm's joints share their configuration's.
    """
    if any(c.arm.urdf for c in cfgs):
        # a coupled arm's joints are one plant, not runs of their own (sim.batch.coupled_arm)
        from sim.batch.coupled_arm import run_coupled
        rest = [c for c in cfgs if not c.arm.urdf]
        if links and any(lk is not None for lk in links):
            raise ValueError("a coupled arm's simulator draws its link; it takes no given one")
        done = iter(run_batch(rest, record, progress, oracle_force) if rest else [])
        return [run_coupled(c) if c.arm.urdf else next(done) for c in cfgs]
    flat: list[Config] = []
    owner: list[tuple[int, int]] = []             # (config, joint) of each flat run
    for i, c in enumerate(cfgs):
        jcs = joint_configs(c)
        flat.extend(jcs)
        owner.extend((i, k) for k in range(len(jcs)))
    flat_links = [links[i] for i, _ in owner] if links else None
    runs = _run_flat(flat, record, progress, oracle_force, flat_links)
    results: list[RunResult] = []
    for i, c in enumerate(cfgs):
        mine = [r for r, (j, _) in zip(runs, owner) if j == i]
        if c.joints == 1 and not c.joint:
            results.append(mine[0])
            continue
        traces = None
        if record:
            traces = {k: np.stack([r.traces[k] for r in mine], axis=1)  # type: ignore[index]
                      for k in mine[0].traces}                            # type: ignore[union-attr]
        results.append(RunResult(c, {"joints": [r.metrics for r in mine]}, traces, mine[0].link,
                                 joints=[r.metrics for r in mine]))
    return results


def _run_flat(cfgs: list[Config], record: bool, progress: Callable[[int, int], None] | None,
              oracle_force: bool, links: list[Link | None] | None = None) -> list[RunResult]:
    groups: dict[tuple, list[int]] = {}
    for i, c in enumerate(cfgs):
        groups.setdefault(_group_key(c), []).append(i)
    results: list[RunResult | None] = [None] * len(cfgs)
    done = [0]
    total_steps = sum(len(ix) * round(cfgs[ix[0]].sim.duration_s / cfgs[ix[0]].sim.dt_s)
                      for ix in groups.values())

    def tick(steps: int, batch: int) -> None:
        done[0] += steps * batch
        if progress:
            progress(done[0], total_steps)

    for idx in groups.values():
        group_links = [links[i] for i in idx] if links else None
        for i, r in zip(idx, _run_group([cfgs[i] for i in idx], record, tick, oracle_force,
                                        group_links)):
            results[i] = r
    return results  # type: ignore[return-value]


def run(cfg: Config, record: bool = False) -> RunResult:
    """Simulate one configuration."""
    return run_batch([cfg], record=record)[0]


# runs below which a group stays on one thread (a part's fixed cost outweighs another core)
MIN_PART_RUNS = 16


def _workers(runs: int) -> int:
    """Threads for a group of this many runs: the cores this process may use, each part of
    at least `MIN_PART_RUNS` runs."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:                      # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, runs // MIN_PART_RUNS))


def _run_group(cfgs: list[Config], record: bool, tick: Callable[[int, int], None],
               oracle_force: bool = False, links: list[Link | None] | None = None
               ) -> list[RunResult]:
    """A group's runs in parts, one compiled batch each, advanced side by side on threads (the
    crate's loop runs without the GIL); the runs are independent, so the parts change no
    result."""
    c0 = cfgs[0]
    B = len(cfgs)
    dt = c0.sim.dt_s
    n_steps = int(round(c0.sim.duration_s / dt))
    parts = [list(ix) for ix in np.array_split(np.arange(B), _workers(B))]
    built = [_part([cfgs[i] for i in ix], [links[i] for i in ix] if links else None, n_steps, dt,
                   oracle_force, record) for ix in parts]
    chunk = max(1, n_steps // 100)
    batches = [b for b, _ in built]
    lock = threading.Lock()

    def advance(batch: Any, runs: int) -> None:
        # each part runs to its end at its own pace (not chunk by chunk in step with the
        # others): on a busy host, a part whose thread waits for a core holds no other back
        while batch.n < n_steps:
            steps = batch.run(chunk)
            with lock:
                tick(steps, runs)

    if len(batches) == 1:
        advance(batches[0], B)
    else:
        with ThreadPoolExecutor(len(batches)) as pool:
            for f in [pool.submit(advance, b, len(ix)) for b, ix in zip(batches, parts)]:
                f.result()
    out: list[RunResult | None] = [None] * B
    for ix, (batch, loss) in zip(parts, built):
        res = metrics_of_totals(*batch.totals(), dt)
        tr = None
        if record:
            tr = dict(zip(TRACE_SIGNALS, batch.traces().reshape(len(TRACE_SIGNALS), n_steps, len(ix))))
        for j, i in enumerate(ix):
            lk = {"m2s_loss": float(loss[0][j]), "s2m_loss": float(loss[1][j])}
            traces = {k: a[:, j].copy() for k, a in tr.items()} if tr is not None else None
            out[i] = RunResult(cfgs[i], res[j], traces, lk)
    return out  # type: ignore[return-value]


def _part(cfgs: list[Config], links: list[Link | None] | None, n_steps: int, dt: float,
          oracle_force: bool, record: bool) -> tuple[Any, tuple[np.ndarray, np.ndarray]]:
    """The compiled batch of these runs, and each run's lost fraction of packets per direction."""
    new_m2s, m2s_of, ring_m2s, inj_m2s = _channel_tables(cfgs, "m2s", n_steps, dt, links)
    new_s2m, s2m_of, ring_s2m, inj_s2m = _channel_tables(cfgs, "s2m", n_steps, dt, links)
    fwd_delay = np.array([int(round(c.link.m2s.delay_ms * 1e-3 / dt)) for c in cfgs], dtype=np.int64)
    mps = [measure_params(c) for c in cfgs]
    sensor = (mps[0].quantized, mps[0].fields, mps[0].delay_samples,
              tuple(_lanes([getattr(m, f) for m in mps])
                    for f in ("resolution_deg", "alpha", "p_max_deg", "v_max_dps")))
    batch = core.Batch(_groups(cfgs, dt), batch_plant(cfgs), sensor, dt, n_steps,
                        np.ascontiguousarray(new_m2s), m2s_of, np.ascontiguousarray(new_s2m),
                        s2m_of, max(ring_m2s, ring_s2m), oracle_force, fwd_delay,
                        highpass_coeffs(HP_CUTOFF_HZ, dt), record)
    return batch, (inj_m2s["loss"], inj_s2m["loss"])


def _column(vals: list[Any]) -> Any:
    """One value for every run where they agree, else one per run."""
    return float(vals[0]) if all(v == vals[0] for v in vals) else np.asarray(vals, dtype=float)


def _lanes(vals: list[Any]) -> Any:
    """`_column` over the lanes [masters | slaves], each run's value on both."""
    c = _column(vals)
    return c if type(c) is float else np.concatenate([c, c])


def batch_plant(cfgs: list[Config]) -> Any:
    """The true plants of a group's runs in the crate (`common/core/src/plant.rs`): 2B lanes,
    each run's master (pushed by its operator) then each run's slave (by its wall)."""
    c0 = cfgs[0]
    pps = [plant_params(c) for c in cfgs]
    ops_ = [operator_params(c) for c in cfgs]
    wps = [wall_params(c) for c in cfgs]
    op0 = ops_[0]
    return core.Plant(2 * len(cfgs), len(cfgs), tuple(_lanes([getattr(p, f) for p in pps]) for f in PLANT_FIELDS),
                       op0.kind, (list(op0.script_t), list(op0.script_x)),
                       tuple(_column([getattr(o, f) for o in ops_]) for f in OPERATOR_FIELDS),
                       tuple(_column([getattr(w, f) for w in wps]) for f in WALL_FIELDS),
                       c0.sim.integrator, c0.sim.substeps)


def _groups(cfgs: list[Config], dt: float) -> list[tuple[list[int], Any, Any]]:
    """(runs, master's step, slave's step) of each estimator kind among the runs: the crate's
    side step (`common/core/src/side.rs`) with the runs as its joints, always coupled (the
    simulated link never times out)."""
    out = []
    for kind in dict.fromkeys(c.estimator.kind for c in cfgs):
        runs = [i for i, c in enumerate(cfgs) if c.estimator.kind == kind]
        sub = [cfgs[i] for i in runs]
        c0 = sub[0]
        cps = [coupling_params(c) for c in sub]
        law = stack([c.law for c in cps])
        common = dict(
            est=make_estimator(kind), ep=stack([estimator_params(c) for c in sub]),
            mode=make_mode(resolve_mode(c0, networked=False)),
            cp=stack_coupling_params(cps, law, dt), u_max=law.u_max, dt=dt,
            timeout_s=float("inf"), ramp_s=c0.runtime.ramp_s, safe_damping=c0.runtime.safe_damping,
            hold_stiffness=c0.runtime.hold_stiffness,
            se=make_state_estimate(c0.measurement.state_estimate),
            sp=stack([state_estimate_params(c, dt) for c in sub]),
            se_to_law=c0.measurement.estimate_feeds == "all", joints=len(sub),
            se_force_fed=FORCE_FED_OBSERVER)
        sides = [SideParams(role=role, **common).core for role in (MASTER, SLAVE)]
        out.append((runs, *sides))
    return out
