"""CPU time of a process and of each of its threads, from /proc (Linux).

Fractions of one core over an interval are two readings' difference over the wall time between
them: what `teleop demo --json` prints as `cpu.master`/`cpu.slave` and `teleop bench side` per
thread. Read outside any loop (a reading opens a file per thread).
"""

from __future__ import annotations

import os

_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _stat(path: str) -> tuple[str, float] | None:
    """(comm, user + system CPU seconds) of one /proc stat file, None if it is gone."""
    try:
        with open(path, "rb") as f:
            raw = f.read().decode("utf-8", "replace")
    except OSError:
        return None
    lo, hi = raw.find("("), raw.rfind(")")
    rest = raw[hi + 2:].split()
    # fields after the name: state, ppid, ... utime (14th of the line), stime (15th)
    return raw[lo + 1:hi], (int(rest[11]) + int(rest[12])) * _TICK_S


def process_cpu_s(pid: int | str = "self") -> float | None:
    """User + system CPU seconds of the whole process (all its threads), None if it is gone."""
    st = _stat(f"/proc/{pid}/stat")
    return None if st is None else st[1]


def thread_cpu_s(pid: int | str = "self", exact: bool = False) -> dict[int, tuple[str, float]]:
    """tid → (thread name, CPU seconds) of every thread of the process now; `exact`: the
    seconds to the nanosecond from schedstat (`thread_cpu_ns`) where the kernel has it, for
    shares over a second or two, which stat's 10-ms clock ticks would round."""
    out: dict[int, tuple[str, float]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for t in tids:
        st = _stat(f"/proc/{pid}/task/{t}/stat")
        if st is not None:
            ns = thread_cpu_ns(int(t), pid) if exact else None
            out[int(t)] = st if ns is None else (st[0], ns * 1e-9)
    return out


def thread_cpu_ns(tid: int, pid: int | str = "self") -> int | None:
    """One thread's CPU time in ns from /proc/<pid>/task/<tid>/schedstat (its first field), to
    the nanosecond where /proc/.../stat counts clock ticks (10 ms); None where the kernel has no
    schedstat or the thread is gone."""
    try:
        with open(f"/proc/{pid}/task/{tid}/schedstat", "rb") as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def by_name(before: dict[int, tuple[str, float]], after: dict[int, tuple[str, float]],
            seconds: float) -> dict[str, float]:
    """Fractions of a core per thread name between two `thread_cpu_s` readings `seconds` apart
    (threads of one name summed; a thread started in between counts from zero)."""
    out: dict[str, float] = {}
    for tid, (name, c) in after.items():
        c0 = before.get(tid, (name, 0.0))[1]
        out[name] = out.get(name, 0.0) + (c - c0) / seconds
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def name_this_thread(name: str) -> None:
    """Give the calling thread `name` (15 bytes at most) as the kernel's thread name, which
    /proc, top and `thread_cpu_s` show (Python's own thread names stay inside Python)."""
    try:
        import ctypes
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        PR_SET_NAME = 15
        libc.prctl(PR_SET_NAME, name.encode()[:15], 0, 0, 0)
    except (OSError, AttributeError):
        pass
