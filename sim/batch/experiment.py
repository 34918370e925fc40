"""The in-process experiment runner: both sides of the teleoperator in one vectorised loop.

`run_batch(configs)` simulates any number of configurations at once. Runs that share the
structural settings (estimator kind, measurement mode, timing, operator profile, delay mode) are
advanced together as one numpy batch; every other key may differ from run to run.

Per control sample n, both sides run the processes' own side step (`common.control.side`) in
its two stages, so every equation has one implementation:

1. measure the true plant;
2. `side_output`: estimator output from its state at n, and the packet of sample n;
3. the link: each side gets the newest packet it has *received* (at zero delay, the other
   side's packet of the same sample);
4. `side_command`: the role's half of the law through the delay mode, saturated, held over the
   period, and the estimator update with the applied command;

then the true plant is integrated over [t_n, t_{n+1}) with the command held. Master and slave are
stacked in one array of 2B (`sim.batch.pair.stacked_role`) so each call serves both sides.

The exchange follows the link: a packet sent at sample k is usable from sample k + ceil(d_k/dt),
d_k its drawn one-way delay; a lost packet never arrives; a side uses the newest packet it has
received, so at zero delay it uses the other side's values of the same sample (with jitter and
``link.playout = "steady"``, the packet the processes' de-jitter buffer would pick instead,
`transport.playout.playout_newest`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from common.config import Config, joint_configs
from common.control.coupling import DIAG_NAMES, coupling_params, make_mode, resolve_mode, stack_coupling_params
from common.control.estimators import EstimatorOutput, EstimatorSpec, estimator_params, make_estimator
from common.control.stack import stack
from common.control.side import COUPLED, SideParams, side_command, side_init, side_output
from common.control.state_estimate import make_state_estimate, state_estimate_params
from common.packet import Packet
from transport.playout import playout_newest, playout_params
from transport.channel import (delay_samples, max_lag_samples, newest_received, sample_delays_s,
                               sample_losses)

from sim.batch.metrics import OnlineMetrics
from sim.batch.pair import stacked_role
from sim.batch.models import (MeasureParams, OperatorParams, PlantParams, WallParams, cogging_force,
                     measure, measure_init, measure_params, operator_force, operator_params,
                     operator_target, plant_params, wall_force, wall_params)

TRACE_SIGNALS = (
    "t", "x_m", "v_m", "x_s", "v_s", "x1_m", "x2_m", "x1_s", "x2_s", "x_h",
    "u_m", "u_s", "uf_m", "uf_s", "f_m", "f_s", "that_m", "that_s",
    "sigma_m", "sigma_s", "phihat_m", "phihat_s", "psihat_m", "psihat_s",
    "age_m", "age_s", "uraw_m", "uraw_s",
    "rx1_m", "rx2_m", "ruf_m", "rx1_s", "rx2_s", "ruf_s", "uc_m", "uc_s", "chi_m", "chi_s",
) + tuple(f"{d}_{side}" for d in DIAG_NAMES for side in "ms")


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


def _stack(objs: list[Any], double: bool) -> Any:
    """A dataclass of per-run parameters: equal fields stay scalars, others become arrays."""
    return stack(objs, double)


def _channel_tables(cfgs: list[Config], direction: str, n_steps: int, dt: float,
                    links: list[Link | None] | None = None
                    ) -> tuple[np.ndarray, int, dict[str, np.ndarray]]:
    """Newest-received table (N × B), the ring size needed, and what the draws injected. A run
    with a `Link` of its own takes that direction's table instead of drawing one."""
    newest = np.empty((n_steps, len(cfgs)), dtype=np.int64)   # row n: what each run has at n
    lag = 0
    lost_frac = np.zeros(len(cfgs))
    for i, c in enumerate(cfgs):
        given = links[i] if links else None
        if given is not None:
            newest[:, i] = given.table(direction, n_steps)
            has = newest[:, i] >= 0                 # before a first packet, nothing is read
            lag = max(lag, int((np.arange(n_steps)[has] - newest[has, i]).max(initial=0)))
            continue
        ch = getattr(c.link, direction)
        rng = np.random.default_rng([c.link.seed, 0 if direction == "m2s" else 1])
        d = delay_samples(sample_delays_s(rng, n_steps, ch), dt)
        lost = sample_losses(rng, n_steps, ch)
        arrival = np.arange(n_steps) + d
        pp = playout_params(c)
        if pp.steady and ch.jitter_ms > 0:
            # the processes' de-jitter buffer (with no jitter it picks the newest anyway)
            newest[:, i] = playout_newest(arrival, lost, n_steps, pp)
            lag = max(lag, max_lag_samples(ch, dt) + pp.max_extra)
        else:
            newest[:, i] = newest_received(arrival, lost, n_steps)
            lag = max(lag, max_lag_samples(ch, dt))
        lost_frac[i] = lost.mean()
    return newest, lag + 1, {"loss": lost_frac}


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


class PacketExchange:
    """The simulated link of a batch: every packet sent, and what each side holds of the
    other's at each sample (the newest received, per the drawn delays and losses)."""

    def __init__(self, cfgs: list[Config], n_steps: int, dt: float, aux: bool,
                 links: list[Link | None] | None = None):
        B = self.B = len(cfgs)
        self.new_m2s, ring_m2s, self.inj_m2s = _channel_tables(cfgs, "m2s", n_steps, dt, links)
        self.new_s2m, ring_s2m, self.inj_s2m = _channel_tables(cfgs, "s2m", n_steps, dt, links)
        self.R = max(ring_m2s, ring_s2m)
        # zero delay, no loss on a direction: every run uses the packet of the same sample
        self.same_m2s = bool((self.new_m2s == np.arange(n_steps)[:, None]).all())
        self.same_s2m = bool((self.new_s2m == np.arange(n_steps)[:, None]).all())
        self.aux = aux                    # plain sends no mode values: the ring stays zero there
        W = len(Packet._fields)
        self.ring = np.zeros((self.R, W, 2 * B))     # sent packets per sample, both sides
        self.held = np.zeros((W, 2 * B))    # [what the master holds of the slave | the reverse]
        self.held_m, self.held_s = self.held[:, :B], self.held[:, B:]
        self.last_m = np.full(B, -1)        # sample of the packet each side holds
        self.last_s = np.full(B, -1)
        self.cols = np.arange(B)

    def send(self, n: int, pk: Packet) -> None:
        slot = self.ring[n % self.R]
        slot[0], slot[1], slot[2] = pk.x1, pk.x2, pk.u_f
        if self.aux:
            slot[3], slot[4], slot[5] = pk.a0, pk.a1, pk.a2

    def receive(self, n: int, oracle_force: bool = False) -> Packet:
        """What each side holds at sample n, stacked [master's | slave's]."""
        B, R, ring, cols, slot = self.B, self.R, self.ring, self.cols, n % self.R
        k_s = self.new_s2m[n]                    # newest slave packet the master has
        if self.same_s2m:
            self.held_m[:] = ring[slot, :, B:]
        else:
            upd = k_s > self.last_m
            if upd.any():
                self.held_m[:, upd] = ring[k_s[upd] % R, :, B + cols[upd]].T
        self.last_m = k_s
        k_m = self.new_m2s[n]
        if self.same_m2s:
            self.held_s[:] = ring[slot, :, :B]
        else:
            upd = k_m > self.last_s
            if upd.any():
                self.held_s[:, upd] = ring[k_m[upd] % R, :, cols[upd]].T
        self.last_s = k_m
        if oracle_force:                         # study only: a zero-delay force channel
            self.held_m[2] = ring[slot, 2, B:]
            self.held_s[2] = ring[slot, 2, :B]
        return Packet(*self.held)


def _run_group(cfgs: list[Config], record: bool, tick: Callable[[int, int], None],
               oracle_force: bool = False, links: list[Link | None] | None = None
               ) -> list[RunResult]:
    c0 = cfgs[0]
    B = len(cfgs)
    dt = c0.sim.dt_s
    n_steps = int(round(c0.sim.duration_s / dt))
    sp = _side_params(cfgs, dt, full_output=record)
    pp: PlantParams = _stack([plant_params(c) for c in cfgs], double=True)
    op: OperatorParams = _stack([operator_params(c) for c in cfgs], double=False)
    wp: WallParams = _stack([wall_params(c) for c in cfgs], double=False)
    mp: MeasureParams = _stack([measure_params(c) for c in cfgs], double=True)
    link = PacketExchange(cfgs, n_steps, dt, aux=sp.mode.name != "plain", links=links)
    fwd_delay = np.array([int(round(c.link.m2s.delay_ms * 1e-3 / dt)) for c in cfgs])
    Rm = int(fwd_delay.max()) + 1
    xm_hist = np.zeros((Rm, B))               # the master's true positions, for the comp. error
    cols = np.arange(B)

    # true plant of both sides, stacked [master | slave]
    x = np.zeros(2 * B)
    v = np.zeros(2 * B)
    ms = measure_init(mp, x, v)
    ss = side_init(sp, x.copy(), v.copy(), phase=COUPLED)
    metrics = OnlineMetrics(B, dt)
    tr = {k: np.zeros((n_steps, B)) for k in TRACE_SIGNALS} if record else None
    plant = StackedPlant(pp, op, wp, B, dt, c0.sim.substeps, c0.sim.integrator)
    chunk = max(1, n_steps // 100)
    with np.errstate(all="ignore"):
        for n in range(n_steps):
            t = n * dt
            ms, x1, x2 = measure(mp, ms, x, v, dt)
            sent = side_output(sp, ss, x1, x2)            # the packet of sample n, both sides
            link.send(n, sent.packet)
            ss, out = side_command(sp, ss, sent, link.receive(n, oracle_force), 0.0)
            u = out.u
            # metrics at sample n, on true states and true forces
            uf = sent.out.u_f
            fm = operator_force(op, x[:B], v[:B], t)
            fs = wall_force(wp, x[B:], v[B:])
            xm_hist[n % Rm] = x[:B]
            xmd = x[:B] if Rm == 1 else xm_hist[(n - np.minimum(fwd_delay, n)) % Rm, cols]
            metrics.add(x[:B], x[B:], xmd, fm, fs, uf[:B], uf[B:])
            if tr is not None:
                _record(tr, n, t, dt, B, x, v, x1, x2, u, out, sent.out, fm, fs, op, link)
            x, v = plant.step(x, v, u, t)                  # true plant over [t_n, t_n+1)
            if (n + 1) % chunk == 0 or n + 1 == n_steps:
                tick(chunk if (n + 1) % chunk == 0 else (n + 1) % chunk, B)

    res = metrics.result()
    out_ = []
    for i, c in enumerate(cfgs):
        lk = {"m2s_loss": float(link.inj_m2s["loss"][i]), "s2m_loss": float(link.inj_s2m["loss"][i])}
        traces = {k: a[:, i].copy() for k, a in tr.items()} if tr is not None else None
        out_.append(RunResult(c, res[i], traces, lk))
    return out_


def _side_params(cfgs: list[Config], dt: float, full_output: bool) -> SideParams:
    """One `SideParams` for both sides of every run of a group, stacked [master | slave]: always
    coupled (the simulated link never times out), the estimators of the runs behind one bank."""
    B = len(cfgs)
    cps = [coupling_params(c) for c in cfgs]
    law = _stack([c.law for c in cps], double=True)
    bank = EstimatorBank(cfgs, full_output)
    c0 = cfgs[0]
    return SideParams(
        role=stacked_role(B), est=bank.spec, ep=None,
        mode=make_mode(resolve_mode(c0, networked=False)),
        cp=stack_coupling_params(cps + cps, law, dt), u_max=law.u_max, dt=dt,
        timeout_s=float("inf"), ramp_s=c0.runtime.ramp_s, safe_damping=c0.runtime.safe_damping,
        hold_stiffness=c0.runtime.hold_stiffness,
        se=make_state_estimate(c0.measurement.state_estimate),
        sp=_stack([state_estimate_params(c, dt) for c in cfgs], double=True),
        se_to_law=c0.measurement.estimate_feeds == "all")


def _half(v: Any, B: int, side: int) -> Any:
    return v[side * B:(side + 1) * B] if isinstance(v, np.ndarray) and v.shape[-1] == 2 * B else v


def _record(tr: dict, n: int, t: float, dt: float, B: int, x: np.ndarray, v: np.ndarray, x1: np.ndarray,
            x2: np.ndarray, u: np.ndarray, out: Any, o: Any, fm: Any, fs: Any, op: Any,
            link: PacketExchange) -> None:
    """Row n of the traces (`TRACE_SIGNALS`)."""
    held = link.held
    row = {"t": t, "x_h": operator_target(op, t)[1], "f_m": fm, "f_s": fs}
    for side, s in ((0, "m"), (1, "s")):
        sl = slice(side * B, (side + 1) * B)
        row.update({
            f"x_{s}": x[sl], f"v_{s}": v[sl], f"x1_{s}": x1[sl], f"x2_{s}": x2[sl], f"u_{s}": u[sl],
            f"uf_{s}": o.u_f[sl], f"that_{s}": o.t_hat[sl], f"sigma_{s}": o.sigma[sl],
            f"phihat_{s}": o.phi_hat[sl], f"psihat_{s}": o.psi_hat[sl], f"uc_{s}": o.u_c[sl],
            f"chi_{s}": o.chi[sl], f"uraw_{s}": _half(out.u_raw, B, side),
            f"rx1_{s}": held[0, sl], f"rx2_{s}": held[1, sl], f"ruf_{s}": held[2, sl]})
        for name, d in zip(DIAG_NAMES, out.diag):
            row[f"{name}_{s}"] = _half(d, B, side)
    row["age_m"], row["age_s"] = (n - link.last_m) * dt, (n - link.last_s) * dt
    for k, val in row.items():
        tr[k][n] = val


class EstimatorBank:
    """The estimators of a batch, where runs may use different kinds.

    With one kind the whole stacked array goes through it; otherwise each kind runs on the
    indices of its runs (both sides), and the outputs are scattered back.
    """

    def __init__(self, cfgs: list[Config], full: bool = False):
        B = len(cfgs)
        self.full = full              # every output field merged (for traces), else u_f alone
        kinds = list(dict.fromkeys(c.estimator.kind for c in cfgs))
        self.parts = []
        for k in kinds:
            runs = np.array([i for i, c in enumerate(cfgs) if c.estimator.kind == k])
            idx = np.concatenate([runs, runs + B])
            ep = _stack([estimator_params(cfgs[i]) for i in runs], double=True)
            self.parts.append((make_estimator(k), idx, ep))
        self.single = len(self.parts) == 1
        self.n = 2 * B

    @property
    def spec(self) -> EstimatorSpec:
        """The bank as one estimator (its parameters are its own: `ep` is not used)."""
        return EstimatorSpec("bank", lambda ep, x1, x2: self.init(x1, x2),
                             lambda ep, es, x1, x2: self.output(es, x1, x2),
                             lambda ep, es, o, x1, x2, u, dt: self.update(es, o, x1, x2, u, dt))

    def init(self, x1: np.ndarray, x2: np.ndarray) -> list:
        return [spec.init(ep, x1[idx], x2[idx]) for spec, idx, ep in self.parts]

    def output(self, es: list, x1: np.ndarray, x2: np.ndarray) -> Any:
        if self.single:
            spec, _, ep = self.parts[0]
            return spec.output(ep, es[0], x1, x2)
        outs = [spec.output(ep, s, x1[idx], x2[idx]) for (spec, idx, ep), s in zip(self.parts, es)]
        names = EstimatorOutput._fields if self.full else ("u_f",)
        merged = {}
        for name in names:
            a = np.empty(self.n)
            for (_, idx, _), o in zip(self.parts, outs):
                a[idx] = getattr(o, name)
            merged[name] = a
        return _Merged(merged, outs)

    def update(self, es: list, o: Any, x1: np.ndarray, x2: np.ndarray, u: np.ndarray, dt: float
               ) -> list:
        if self.single:
            spec, _, ep = self.parts[0]
            return [spec.update(ep, es[0], o, x1, x2, u, dt)]
        return [spec.update(ep, s, ok, x1[idx], x2[idx], u[idx], dt)
                for (spec, idx, ep), s, ok in zip(self.parts, es, o.parts)]


class _Merged:
    def __init__(self, fields_: dict[str, np.ndarray], parts: list):
        self.__dict__.update(fields_)
        self.parts = parts


class StackedPlant:
    """Both true plants, stacked [master | slave], integrated with the command held.

    The same dynamics as `models.integrate` with `models.operator_force` on the master and
    `models.wall_force` on the slave (a test checks they agree), written with fewer numpy calls
    because this is the simulator's inner loop.
    """

    def __init__(self, pp: PlantParams, op: OperatorParams, wp: WallParams, B: int, dt: float,
                 substeps: int, method: str):
        self.pp, self.op, self.wp, self.B = pp, op, wp, B
        self.h = dt / substeps
        self.substeps = substeps
        self.method = method
        full = lambda a: np.broadcast_to(np.asarray(a, dtype=float), (2 * B,)).copy()  # noqa: E731
        half = lambda a: np.broadcast_to(np.asarray(a, dtype=float), (B,))  # noqa: E731
        self.inv_m = 1.0 / full(pp.mass)
        self.damping = full(pp.damping)
        self.coulomb = np.any(pp.coulomb)
        self.cogging = np.any(pp.cogging)
        # one spring-damper per joint: the operator's on the master, the wall's on the slave
        self.k = np.concatenate([half(op.stiffness), half(wp.stiffness)])
        self.d = np.concatenate([half(op.damping), half(wp.damping)])
        self.x0 = np.concatenate([np.zeros(B), half(wp.position)])
        self.wall = half(wp.position)

    def accel(self, x: np.ndarray, v: np.ndarray, ku: np.ndarray, t: float) -> np.ndarray:
        B = self.B
        active, x_h = operator_target(self.op, t)
        self.x0[:B] = x_h
        f = self.x0 - x
        f *= self.k
        f -= self.d * v
        fs = f[B:]
        np.minimum(fs, 0.0, out=fs)          # the wall only pushes ...
        fs *= x[B:] > self.wall              # ... and only while penetrated
        if type(active) is float:
            if not active:
                f[:B] = 0.0
        else:
            f[:B] *= active
        f += ku
        f -= self.damping * v
        if self.coulomb:
            f -= self.pp.coulomb * np.sign(v)
        if self.cogging:
            f += cogging_force(self.pp, x)
        f *= self.inv_m
        return f

    def step(self, x: np.ndarray, v: np.ndarray, u: np.ndarray, t0: float
             ) -> tuple[np.ndarray, np.ndarray]:
        ku = self.pp.force_coeff * u
        h = self.h
        t = t0
        for _ in range(self.substeps):
            if self.method == "rk4":
                a1 = self.accel(x, v, ku, t)
                vb = v + (0.5 * h) * a1
                a2 = self.accel(x + (0.5 * h) * v, vb, ku, t + 0.5 * h)
                vc = v + (0.5 * h) * a2
                a3 = self.accel(x + (0.5 * h) * vb, vc, ku, t + 0.5 * h)
                vd = v + h * a3
                a4 = self.accel(x + h * vc, vd, ku, t + h)
                x = x + (h / 6.0) * (v + 2.0 * (vb + vc) + vd)
                v = v + (h / 6.0) * (a1 + 2.0 * (a2 + a3) + a4)
            else:
                v = v + h * self.accel(x, v, ku, t)
                x = x + h * v
            t += h
        return x, v
