"""`teleop export lerobot LOG.mcap... --out DIR`: sessions as a LeRobot dataset (v3.0 layout).

Each session (a master's and a slave's log that name each other's link epoch,
`common.log.pair.one_session`) is one episode. Its frames are taken at `fps` over the time both
sides ran the experiment, on the master's log clock (the slave's log moved onto it by
`common.log.pair.log_offset_ns`): each side's 1 kHz ticks go through a causal 2nd-order
Butterworth low-pass (cut-off `CUTOFF_OF_FPS` × fps, below the frames' Nyquist rate) and a frame
holds the newest filtered sample at or before its time. Values are in SI units at the joint, as
the controller sees it, converted through each side's logged config: rad = deg /
can.position_deg_per_rad, N·m = force unit × can.torque_nm_per_unit (the sense of
can.direction and the zero of can.zero_offset_deg are the drive's, not applied).

- ``observation.state``: the slave's position and velocity per joint (rad, rad/s);
- ``observation.effort``: the slave's estimated external force per joint (u_f, N·m);
- ``action``: the master's position, velocity and estimated external force per joint: the
  leader that a learned policy replaces.

The files and keys are LeRobot's (``lerobot.datasets.utils``: ``DEFAULT_DATA_PATH``,
``DEFAULT_EPISODES_PATH``, ``DEFAULT_TASKS_PATH``, ``INFO_PATH``, ``STATS_PATH``, the defaults of
``DatasetInfo``; ``lerobot.utils.constants.DEFAULT_FEATURES``; the episode columns of
``LeRobotDatasetMetadata._save_episode_metadata``; the statistics of
``compute_stats.get_feature_stats``, whose quantiles are computed here exactly). A session whose
loop was degraded (a safe-mode spell in its experiment, or more than `MAX_MISSED_FRACTION` of a
side's deadlines missed) is refused unless ``--allow-degraded``, which flags it in its episode's
``teleop/degraded`` column. docs/datasets.md says the convention.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.config import joint_configs
from common.errors import LogError, TeleopError
from common.log.mcaplog import LogData, read_log
from common.log.pair import epochs, log_offset_ns, one_session, side_role

from sim.logs.metrics import experiment_window
from sim.logs.replay import log_config

CODEBASE_VERSION = "v3.0"
# lerobot.datasets.utils: DEFAULT_CHUNK_SIZE, DEFAULT_DATA_FILE_SIZE_IN_MB,
# DEFAULT_VIDEO_FILE_SIZE_IN_MB and the path templates
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
TASKS_PATH = "meta/tasks.parquet"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)      # compute_stats.DEFAULT_QUANTILES
ROBOT_TYPE = "teleop"

CUTOFF_OF_FPS = 0.4          # the low-pass cut-off, times the frame rate (its Nyquist rate: 0.5)
MAX_MISSED_FRACTION = 0.01   # of a side's deadlines in the experiment, for a session to be kept
DEFAULT_FPS = 50
DEFAULT_TASK = "bilateral teleoperation"
SAFE_PHASE = 3               # common.control.side.Phase.SAFE


class SetupError(TeleopError, ValueError):
    """An export that cannot be made from these inputs."""


# -- sessions -------------------------------------------------------------------------------------

@dataclass
class Side:
    """One side of a session: its log, config and experiment ticks, its values in SI."""
    role: str
    log: LogData
    dt: float
    joints: int
    ticks: dict[str, np.ndarray]         # the experiment window's ticks
    rad_per_deg: np.ndarray              # per joint
    nm_per_unit: np.ndarray
    degraded: list[str] = field(default_factory=list)


@dataclass
class Session:
    master: Side
    slave: Side
    offset_ns: int                       # the master's log clock minus the slave's

    @property
    def name(self) -> str:
        return f"{self.master.log.path} + {self.slave.log.path}"

    @property
    def degraded(self) -> list[str]:
        return self.master.degraded + self.slave.degraded


def side_of(d: LogData) -> Side:
    """A side's log read for export; refuses a log that is not one side's of a real run."""
    role = side_role(d)
    if role is None:
        what = ("both sides' ticks (a simulator's log, not a session's)"
                if "/master/tick" in d.messages else "no /master/tick or /slave/tick channel")
        raise SetupError(f"{d.path}: not a teleop side's log ({what})")
    cfg = log_config(d)
    a = d.arrays(f"/{role}/tick")
    duration = cfg.runtime.duration_s
    w = experiment_window(a, duration if duration > 0 else None)
    if not w.any():
        raise SetupError(f"{d.path}: the {role} never ran its experiment (never coupled)")
    ticks = {k: v[w] for k, v in a.items()}
    jc = joint_configs(cfg)
    side = Side(role, d, cfg.runtime.period_s, cfg.joints, ticks,
                np.array([1.0 / c.can.position_deg_per_rad for c in jc]),
                np.array([c.can.torque_nm_per_unit for c in jc]))
    side.degraded = quality(side)
    return side


def quality(side: Side) -> list[str]:
    """Why a side's experiment is degraded: a safe-mode spell, too many deadlines missed."""
    a, out = side.ticks, []
    safe = np.flatnonzero(a["phase"] == SAFE_PHASE)
    if len(safe):
        out.append(f"the {side.role} was in safe mode for {len(safe)} ticks from t = "
                   f"{a['t_s'][safe[0]]:.3f} s")
    missed = int(np.nan_to_num(a["missed"]).sum())
    deadlines = len(a["t_s"]) + missed
    if missed > MAX_MISSED_FRACTION * deadlines:
        out.append(f"the {side.role} missed {missed} of {deadlines} deadlines "
                   f"({missed / deadlines:.1%}, more than {MAX_MISSED_FRACTION:.0%})")
    return out


def sessions(paths: list[str]) -> list[Session]:
    """The sessions among `paths`, in the order they ran; every log must be in one."""
    logs = []
    for p in paths:
        try:
            logs.append(read_log(p))
        except LogError as err:
            raise SetupError(str(err)) from None
    sides = [side_of(d) for d in logs]
    masters = [s for s in sides if s.role == "master"]
    slaves = [s for s in sides if s.role == "slave"]
    out, used = [], set()
    for m in masters:
        mates = [s for s in slaves if one_session(m.log, s.log)]
        if len(mates) != 1:
            raise SetupError(_unpaired(m, len(mates)))
        s = mates[0]
        used.add(id(s))
        if m.joints != s.joints:
            raise SetupError(f"{m.log.path} drives {m.joints} joints, {s.log.path} {s.joints}")
        out.append(Session(m, s, int(round(log_offset_ns(m.log, s.log)))))
    for s in slaves:
        if id(s) not in used:
            raise SetupError(_unpaired(s, 0))
    if not out:
        raise SetupError("no session: give each session's master log and slave log")
    return sorted(out, key=lambda x: int(x.master.ticks["log_time_ns"][0]))


def _unpaired(side: Side, mates: int) -> str:
    other = "slave" if side.role == "master" else "master"
    if mates:
        return (f"{side.log.path}: {mates} {other} logs are of its session (its peer restarted "
                f"during its run); an episode is one process of each side")
    own, _ = epochs(side.log, side.role)
    epoch = f"epoch {min(own):#018x}" if own else "no link epoch"
    return (f"{side.log.path}: no {other} log among the files is of its session ({epoch}); "
            f"a session needs the master's and the slave's log of one run")


# -- resampling -----------------------------------------------------------------------------------

def lowpass_coeffs(fc: float, dt: float) -> tuple[float, float, float, float, float]:
    """2nd-order Butterworth low-pass by the bilinear transform: (b0, b1, b2, a1, a2)."""
    k = math.tan(math.pi * fc * dt)
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b0 = k * k * norm
    return b0, 2.0 * b0, b0, 2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm


def causal_lowpass(x: np.ndarray, fc: float, dt: float) -> np.ndarray:
    """Each column of `x` (samples × channels) filtered forward in time, started at rest at its
    first value (no start-up transient)."""
    b0, b1, b2, a1, a2 = lowpass_coeffs(fc, dt)
    out = []
    # a channel at a time on Python floats: ~20x faster than a numpy row per sample
    for col in np.asarray(x, dtype=float).T.tolist():
        x1 = x2 = y1 = y2 = col[0]
        y = []
        for xn in col:
            yn = b0 * xn + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
            y.append(yn)
            x2, x1, y2, y1 = x1, xn, y1, yn
        out.append(y)
    return np.array(out).T.reshape(np.shape(x))


def side_samples(side: Side, fields: tuple[str, ...], shift_ns: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """A side's `fields` on its deadline grid, a missed deadline holding the tick before:
    (each sample's time on the master's log clock, ns; the values, samples × channels). A
    field is one column per joint."""
    a, dt = side.ticks, side.dt
    n = np.round(a["t_s"] / dt).astype(np.int64)
    n -= n[0]
    vals = np.concatenate([a[f].reshape(len(n), -1).astype(float) for f in fields], axis=1)
    grid = np.full((int(n[-1]) + 1, vals.shape[1]), np.nan)
    grid[n] = vals
    # a missed deadline, or a value the side did not have, holds the one before
    ok = np.isfinite(grid)
    idx = np.where(ok, np.arange(len(grid))[:, None], 0)
    np.maximum.accumulate(idx, axis=0, out=idx)
    grid = np.take_along_axis(grid, idx, axis=0)
    if not np.isfinite(grid).all():
        raise SetupError(f"{side.log.path}: the {side.role}'s {', '.join(fields)} have no value "
                         f"at the start of its experiment")
    period_ns = int(round(dt * 1e9))
    t = int(a["log_time_ns"][0]) + shift_ns + np.arange(len(grid), dtype=np.int64) * period_ns
    return t, grid


def at_frames(t: np.ndarray, y: np.ndarray, frames_ns: np.ndarray) -> np.ndarray:
    """The newest sample at or before each frame time (the frames lie within `t`)."""
    return y[np.searchsorted(t, frames_ns, side="right") - 1]


@dataclass
class Episode:
    session: Session
    columns: dict[str, np.ndarray]       # the SI features, frames × width
    start_ns: int                        # the first frame, master's log clock (wall clock)
    length: int


def episode(s: Session, fps: int, cutoff_hz: float) -> Episode:
    """One session's frames."""
    m, sl = s.master, s.slave
    tm, ym = side_samples(m, ("x1", "x2", "u_f"), 0)
    ts, ys = side_samples(sl, ("x1", "x2", "u_f"), s.offset_ns)
    start, end = max(int(tm[0]), int(ts[0])), min(int(tm[-1]), int(ts[-1]))
    if end < start:
        raise SetupError(f"{s.name}: the two sides' experiments do not overlap in time")
    count = int((end - start) * fps // 1_000_000_000) + 1
    frames = start + (np.arange(count, dtype=np.int64) * 1_000_000_000) // fps
    n = m.joints
    si = lambda side: np.concatenate([side.rad_per_deg, side.rad_per_deg, side.nm_per_unit])  # noqa: E731
    fm = at_frames(tm, causal_lowpass(ym, cutoff_hz, m.dt), frames) * si(m)
    fs = at_frames(ts, causal_lowpass(ys, cutoff_hz, sl.dt), frames) * si(sl)
    cols = {"observation.state": fs[:, :2 * n], "observation.effort": fs[:, 2 * n:],
            "action": fm}
    return Episode(s, {k: v.astype(np.float32) for k, v in cols.items()}, start, count)


# -- the dataset ----------------------------------------------------------------------------------

def joint_names(n: int) -> list[str]:
    return ["joint"] if n == 1 else [f"joint{k}" for k in range(n)]


def features(n: int, conv: dict[str, list[float]], low_pass: dict[str, Any]) -> dict[str, dict]:
    """info.json's features: LeRobot's DEFAULT_FEATURES and ours, each with its SI units and
    the conversion and filter that made it."""
    j = joint_names(n)
    rad = {"rad_per_deg": conv["slave_rad_per_deg"]}
    out = {
        "observation.state": {
            "dtype": "float32", "shape": [2 * n], "names": [f"{k}.pos" for k in j] + [f"{k}.vel" for k in j],
            "info": {"units": ["rad"] * n + ["rad/s"] * n, "source": "slave: x1, x2",
                     "conversion": "rad = deg / can.position_deg_per_rad", **rad,
                     "low_pass": low_pass}},
        "observation.effort": {
            "dtype": "float32", "shape": [n], "names": [f"{k}.effort" for k in j],
            "info": {"units": ["N·m"] * n, "source": "slave: u_f, the estimated external force",
                     "conversion": "N·m = force unit × can.torque_nm_per_unit",
                     "nm_per_force_unit": conv["slave_nm_per_unit"], "low_pass": low_pass}},
        "action": {
            "dtype": "float32", "shape": [3 * n],
            "names": [f"{k}.pos" for k in j] + [f"{k}.vel" for k in j] + [f"{k}.effort" for k in j],
            "info": {"units": ["rad"] * n + ["rad/s"] * n + ["N·m"] * n,
                     "source": "master: x1, x2, u_f (the estimated external force)",
                     "conversion": "rad = deg / can.position_deg_per_rad, N·m = force unit × "
                                   "can.torque_nm_per_unit",
                     "rad_per_deg": conv["master_rad_per_deg"],
                     "nm_per_force_unit": conv["master_nm_per_unit"], "low_pass": low_pass}},
    }
    # lerobot.utils.constants.DEFAULT_FEATURES
    out["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    for k in ("frame_index", "episode_index", "index", "task_index"):
        out[k] = {"dtype": "int64", "shape": [1], "names": None}
    return out


def feature_stats(v: np.ndarray) -> dict[str, list]:
    """LeRobot's statistics of one feature (frames × width, or frames): min, max, mean, std,
    count and the quantiles q01..q99, each a list over the feature's width."""
    x = v.reshape(len(v), -1).astype(np.float64)
    out: dict[str, list] = {"min": x.min(axis=0).tolist(), "max": x.max(axis=0).tolist(),
                            "mean": x.mean(axis=0).tolist(), "std": x.std(axis=0).tolist(),
                            "count": [len(x)]}
    for q in QUANTILES:
        out[f"q{int(q * 100):02d}"] = np.quantile(x, q, axis=0).tolist()
    return out


def _column(v: np.ndarray, ft: dict) -> Any:
    """A feature as an Arrow column, as `datasets` stores it: a shape-(1,) feature as plain
    values, a vector as a fixed-size list."""
    import pyarrow as pa
    typ = pa.float32() if ft["dtype"] == "float32" else pa.int64()
    if ft["shape"] == [1]:
        return pa.array(v.reshape(-1), type=typ)
    width = ft["shape"][0]
    return pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1), type=typ), width)


def _tasks_table(tasks: list[str]) -> Any:
    """meta/tasks.parquet as pandas writes LeRobot's DataFrame (``task_index``, indexed by
    ``task``), so that ``pd.read_parquet`` gives it back with its index."""
    import pyarrow as pa
    t = pa.table({"task_index": pa.array(range(len(tasks)), type=pa.int64()),
                  "task": pa.array(tasks, type=pa.string())})
    pandas_md = {"index_columns": ["task"],
                 "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                                     "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
                 "columns": [{"name": "task_index", "field_name": "task_index",
                              "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
                             {"name": "task", "field_name": "task", "pandas_type": "unicode",
                              "numpy_type": "object", "metadata": None}],
                 "creator": {"library": "pyarrow", "version": pa.__version__},
                 "pandas_version": "2.2.0"}
    return t.replace_schema_metadata({b"pandas": json.dumps(pandas_md).encode()})


def _conversions(eps: list[Episode]) -> dict[str, list[float]]:
    """The SI factors, which every episode must share (info.json holds one per feature)."""
    def of(e: Episode) -> dict[str, list[float]]:
        m, s = e.session.master, e.session.slave
        return {"master_rad_per_deg": m.rad_per_deg.tolist(),
                "master_nm_per_unit": m.nm_per_unit.tolist(),
                "slave_rad_per_deg": s.rad_per_deg.tolist(),
                "slave_nm_per_unit": s.nm_per_unit.tolist()}
    first = of(eps[0])
    for e in eps[1:]:
        if of(e) != first:
            raise SetupError(f"{e.session.name}: its can.position_deg_per_rad or "
                             f"can.torque_nm_per_unit differ from {eps[0].session.name}'s; "
                             f"export them to separate datasets")
    return first


def write_dataset(out: Path, eps: list[Episode], fps: int, task: str, cutoff_hz: float) -> dict:
    """The dataset's files under `out`; returns its info.json."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    n = eps[0].session.master.joints
    if any(e.session.master.joints != n for e in eps):
        raise SetupError("the sessions drive different numbers of joints; export them to "
                         "separate datasets")
    low_pass = {"kind": "causal 2nd-order Butterworth (bilinear transform)",
                "cutoff_hz": cutoff_hz, "tick_rate_hz": 1.0 / eps[0].session.master.dt}
    feats = features(n, _conversions(eps), low_pass)
    cols: dict[str, list[np.ndarray]] = {k: [] for k in feats}
    rows, index = [], 0
    for i, e in enumerate(eps):
        frame = np.arange(e.length, dtype=np.int64)
        per = {**e.columns, "timestamp": (frame / fps).astype(np.float32), "frame_index": frame,
               "episode_index": np.full(e.length, i, dtype=np.int64),
               "index": index + frame, "task_index": np.zeros(e.length, dtype=np.int64)}
        for k in feats:
            cols[k].append(per[k])
        s = e.session
        rows.append({"episode_index": i, "tasks": [task], "length": e.length,
                     "data/chunk_index": 0, "data/file_index": 0,
                     "dataset_from_index": index, "dataset_to_index": index + e.length,
                     "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                     "stats": {k: feature_stats(per[k]) for k in feats},
                     "teleop/master_log": str(s.master.log.path),
                     "teleop/slave_log": str(s.slave.log.path),
                     "teleop/start_unix_ns": e.start_ns,
                     "teleop/clock_offset_ns": s.offset_ns,
                     "teleop/degraded": bool(s.degraded),
                     "teleop/degraded_reason": "; ".join(s.degraded)})
        index += e.length
    data = {k: np.concatenate(v) for k, v in cols.items()}
    out.mkdir(parents=True, exist_ok=True)
    # the frames: one row group per episode, as LeRobot's writer leaves them
    table = pa.table({k: _column(data[k], feats[k]) for k in feats})
    path = out / DATA_PATH.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    with pq.ParquetWriter(path, table.schema, compression="snappy") as w:
        for r in rows:
            w.write_table(table.slice(r["dataset_from_index"], r["length"]))
    ep_cols: dict[str, Any] = {}
    for key in [k for k in rows[0] if k != "stats"]:
        ep_cols[key] = [r[key] for r in rows]
    for k in feats:
        for stat in rows[0]["stats"][k]:
            ep_cols[f"stats/{k}/{stat}"] = [r["stats"][k][stat] for r in rows]
    path = out / EPISODES_PATH.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(ep_cols), path)
    pq.write_table(_tasks_table([task]), out / TASKS_PATH)
    stats = {k: feature_stats(data[k]) for k in feats}
    (out / STATS_PATH).write_text(json.dumps(stats, indent=2))
    info = {"codebase_version": CODEBASE_VERSION, "robot_type": ROBOT_TYPE,
            "total_episodes": len(eps), "total_frames": index, "total_tasks": 1,
            "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB, "fps": fps,
            "splits": {"train": f"0:{len(eps)}"}, "data_path": DATA_PATH, "video_path": None,
            "features": feats}
    (out / INFO_PATH).write_text(json.dumps(info, indent=4, ensure_ascii=False))
    return info


def export(paths: list[str], out: Path, fps: int = DEFAULT_FPS, task: str = DEFAULT_TASK,
           allow_degraded: bool = False) -> tuple[dict, list[Episode]]:
    """The dataset of the sessions among `paths` under `out` (which must be empty or new)."""
    if fps <= 0:
        raise SetupError(f"--fps {fps}: a frame rate must be positive")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SetupError(f"--out {out}: exists and is not an empty directory; give a new one")
    found = sessions(paths)
    for side in [x for s in found for x in (s.master, s.slave)]:
        if fps > 1.0 / side.dt + 1e-9:
            raise SetupError(f"--fps {fps} is above {side.log.path}'s tick rate "
                             f"({1.0 / side.dt:g} Hz): a frame needs a tick")
    for s in found:
        if s.degraded and not allow_degraded:
            raise SetupError(f"{s.name}: {'; '.join(s.degraded)}: not exported "
                             f"(--allow-degraded exports it, flagged in its episode's metadata)")
    cutoff = CUTOFF_OF_FPS * fps
    eps = [episode(s, fps, cutoff) for s in found]
    return write_dataset(out, eps, fps, task, cutoff), eps


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", metavar="LOG.mcap",
                   help="each session's master log and slave log (any order; several sessions)")
    p.add_argument("--out", required=True, metavar="DIR", help="the dataset's directory (new)")
    p.add_argument("--fps", type=int, default=DEFAULT_FPS,
                   help=f"frames per second (default {DEFAULT_FPS}; at most the tick rate)")
    p.add_argument("--task", default=DEFAULT_TASK,
                   help=f"the task every episode is of (default {DEFAULT_TASK!r})")
    p.add_argument("--allow-degraded", action="store_true",
                   help="export a session with a safe-mode spell or more than 1 %% missed "
                        "deadlines too, flagged in its episode's metadata")


def run(args: argparse.Namespace) -> int:
    info, eps = export(list(args.files), Path(args.out), args.fps, args.task,
                       args.allow_degraded)
    for i, e in enumerate(eps):
        flag = f"; degraded: {'; '.join(e.session.degraded)}" if e.session.degraded else ""
        print(f"episode {i}: {e.session.name}, {e.length} frames{flag}")
    n = info["total_episodes"]
    print(f"wrote {args.out}: {n} episode{'' if n == 1 else 's'}, {info['total_frames']} frames at "
          f"{args.fps} fps (LeRobot {CODEBASE_VERSION}; low-pass {CUTOFF_OF_FPS * args.fps:g} Hz)")
    return 0
