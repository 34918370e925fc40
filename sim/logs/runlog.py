"""Write a simulated run as an MCAP log with the same channels as the two processes' logs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from common.config import to_dict, to_toml
from common.log.mcaplog import McapSink
from common.runtime.records import TICK_FIELDS, tick_fields

from sim.batch.experiment import RunResult

# tick field -> trace name, per side ("{s}" is m or s)
_MAP = {
    "x1": "x1_{s}", "x2": "x2_{s}", "x_true": "x_{s}", "v_true": "v_{s}", "f_ext_true": "f_{s}",
    "u": "u_{s}", "u_raw": "uraw_{s}", "u_f": "uf_{s}", "t_hat": "that_{s}",
    "sigma": "sigma_{s}", "phi_hat": "phihat_{s}", "psi_hat": "psihat_{s}",
    "remote_x1": "rx1_{s}", "remote_x2": "rx2_{s}", "remote_uf": "ruf_{s}",
    "remote_age_s": "age_{s}", "energy_in": "energy_in_{s}", "energy_out": "energy_out_{s}",
    "dissipated": "dissipated_{s}", "u_c": "uc_{s}", "chi": "chi_{s}",
}


def write_run_mcap(res: RunResult, path: str | Path, source: str = "sim") -> Path:
    """Both sides' ticks of a recorded run on /master/tick and /slave/tick."""
    tr = res.traces
    if tr is None:
        raise ValueError("the run was not recorded (run(cfg, record=True))")
    meta = {"run": {"source": source, "estimator": res.config.estimator.kind},
            "metrics": {k: str(v) for k, v in res.metrics.items()}}
    with McapSink(path, metadata=meta, threaded=False) as sink:
        sink.attachment("config.toml", "application/toml", to_toml(res.config).encode())
        sink.attachment("config.json", "application/json", json.dumps(to_dict(res.config)).encode())
        for role, s in (("master", "m"), ("slave", "s")):
            cid = sink.channel(f"/{role}/tick", "teleop.Tick", tick_fields())
            cols = {k: tr[v.format(s=s)] for k, v in _MAP.items() if v.format(s=s) in tr}
            t = tr["t"]
            xh = tr["x_h"] if role == "master" else np.full(len(t), math.nan)
            for i in range(len(t)):
                rec = {k: 0.0 for k in TICK_FIELDS}
                rec.update({k: float(a[i]) for k, a in cols.items()})
                rec.update(t_s=float(t[i]), seq=i, x_h=float(xh[i]), remote_seq=-1, gain=1.0,
                           phase=2, compute_us=0.0, lateness_us=0.0,
                           remote_a0=0.0, remote_a1=0.0, remote_a2=0.0)
                # dated from the log's open: the run's experiment time on the wall clock
                sink.put(cid, sink.monotonic0_ns + int(round(t[i] * 1e9)), rec)
    return Path(path)
