"""One loop pacer for both sides: absolute deadlines, jitter and compute-time statistics.

`Pacer.wait()` sleeps to the next absolute deadline on ``time.perf_counter_ns()`` (``time.sleep``
to just before it, then a busy-wait of the sleep's measured wake-up latency, at most
``spin_us``), never a relative ``sleep(period)``.
A tick that starts a whole period late is an overrun; the pacer then skips the missed deadlines
instead of bursting to catch up. Statistics go into fixed histograms (1 µs bins), so memory stays
bounded however long the loop runs and nothing is allocated per tick. Its deadlines (`next_ns`)
are CLOCK_MONOTONIC nanoseconds (what perf_counter reads on Linux): a tick record keeps its
deadline so (``deadline_ns``), and the log dates it on the wall clock (`common.log.mcaplog`).

`configure_process()` asks for real-time scheduling, CPU affinity, locked memory and a
garbage-collector policy, each only when configured and allowed, and returns one-line warnings
for what was refused.
"""

from __future__ import annotations

import ctypes
import gc
import os
import sys
import time
from dataclasses import dataclass


from common.runtime.histogram import HIST_US, Histogram  # noqa: F401  (the pacer's histograms)

# The busy-wait covers the sleep's wake-up latency, not a fixed part of the period: a spin of a
# tenth of the period is a tenth of a core per loop, while a real-time thread on this kind of
# machine wakes within a few tens of µs of its timer. The pacer tracks the WAKE_QUANTILE
# quantile of its own overshoots and wakes that much early (never more than `spin_us`).
WAKE_QUANTILE = 0.98
WAKE_STEP_NS = 2000.0
WAKE_MIN_NS = 5000.0
TIMER_SLACK_NS = 1000     # a normal thread's timers are otherwise rounded up to 50 µs late

_PR_SET_TIMERSLACK = 29


def set_timer_slack(ns: int) -> bool:
    """The calling thread's timer slack (prctl PR_SET_TIMERSLACK); False where refused."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        return libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


class Pacer:
    """Paces a loop at a fixed period on absolute deadlines."""

    def __init__(self, period_s: float, spin_us: float = 0.0, align: bool = False,
                 adaptive: bool = True):
        self.period_ns = int(round(period_s * 1e9))
        self.align = align
        self.spin_ns = int(spin_us * 1e3)     # the most the wait busy-waits
        self.adaptive = adaptive
        # the wake-up latency of a sleep the busy-wait covers: a running WAKE_QUANTILE quantile
        # of the measured overshoots, started at the cap (adaptive) or fixed at it
        self.wake_ns = float(self.spin_ns)
        self.next_ns = 0
        self.start_ns = 0
        self.last_start = 0
        self.ticks = 0
        self.overruns = 0
        self.period_jitter = Histogram()     # |actual period − nominal|, µs
        self.lateness = Histogram()          # tick start − deadline, µs
        self.compute = Histogram()           # tick start → end of work, µs
        self.last_compute_ns = 0             # the last tick's (the log writer's gate reads it)
        self._work_start = 0

    def start(self) -> int:
        set_timer_slack(TIMER_SLACK_NS)
        now = time.perf_counter_ns()
        # deadlines on multiples of the period of CLOCK_MONOTONIC (what perf_counter reads on
        # Linux): two loops on one host then tick together, whoever started first
        base = now - now % self.period_ns if self.align else now
        self.next_ns = base
        self.start_ns = base
        self.last_start = 0
        return now

    @property
    def index(self) -> int:
        """The current tick's deadline number since `start`, overrun deadlines included (a
        clock both sides advance at one rate, whatever either skips)."""
        return (self.next_ns - self.start_ns) // self.period_ns

    def wait(self) -> int:
        """Mark the end of this tick's work, sleep to the next deadline; returns the new tick's
        start time (ns)."""
        now = time.perf_counter_ns()
        if self._work_start:
            work = now - self._work_start
            self.last_compute_ns = work
            self.compute.add(work // 1000)
        self.next_ns += self.period_ns
        if now > self.next_ns + self.period_ns:
            # a whole period late: count it and re-anchor instead of bursting to catch up
            missed = (now - self.next_ns) // self.period_ns
            self.overruns += int(missed)
            self.next_ns += missed * self.period_ns
        spin = self.wake_ns
        wake = self.next_ns - int(spin)
        if wake > now:
            time.sleep((wake - now) * 1e-9)
            if self.adaptive and self.spin_ns:
                # stochastic quantile tracking: up by q·step on an overshoot above the estimate,
                # down by (1 − q)·step otherwise; O(1) a tick, no history kept
                over = time.perf_counter_ns() - wake
                spin += WAKE_STEP_NS * (WAKE_QUANTILE if over > spin else WAKE_QUANTILE - 1.0)
                self.wake_ns = min(max(spin, WAKE_MIN_NS), self.spin_ns)
        while True:
            now = time.perf_counter_ns()
            if now >= self.next_ns:
                break
        self.lateness.add((now - self.next_ns) // 1000)
        if self.last_start:
            self.period_jitter.add(abs(now - self.last_start - self.period_ns) // 1000)
        self.last_start = now
        self._work_start = now
        self.ticks += 1
        return now

    def summary(self) -> dict:
        return {"period_us": self.period_ns / 1e3, "ticks": self.ticks, "overruns": self.overruns,
                "spin_us": round(self.wake_ns / 1e3, 1),
                "period_jitter_us": self.period_jitter.summary(),
                "lateness_us": self.lateness.summary(),
                "compute_us": self.compute.summary()}


@dataclass
class ProcessSetup:
    warnings: list[str]
    applied: list[str]


def configure_process(rt_priority: int, cpu: int, lock_memory: bool, switch_interval_s: float
                      ) -> ProcessSetup:
    """Real-time scheduling, affinity, locked memory for this process, when allowed."""
    warnings: list[str] = []
    applied: list[str] = []
    sys.setswitchinterval(switch_interval_s)
    if cpu >= 0:
        try:
            os.sched_setaffinity(0, {cpu})
            applied.append(f"pinned to CPU {cpu}")
        except (OSError, ValueError) as err:
            warnings.append(f"cannot pin to CPU {cpu} ({err}); running unpinned")
    if lock_memory:
        try:
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            MCL_CURRENT, MCL_FUTURE = 1, 2
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
                e = ctypes.get_errno()
                warnings.append(f"cannot lock memory ({os.strerror(e)}); page faults may add latency")
            else:
                applied.append("memory locked")
        except OSError as err:
            warnings.append(f"cannot lock memory ({err})")
    if rt_priority > 0:
        try:
            # the calling thread only: threads started before this (zenoh, the logger) stay normal
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            applied.append(f"SCHED_FIFO priority {rt_priority}")
        except (PermissionError, OSError, AttributeError) as err:
            warnings.append(f"real-time priority {rt_priority} refused ({err}); "
                            "jitter will be higher (run as root or grant CAP_SYS_NICE)")
    return ProcessSetup(warnings, applied)


def apply_gc_policy(policy: str) -> None:
    """Keep the collector from pausing the loop: freeze what exists, or disable it."""
    if policy == "default":
        return
    gc.collect()
    gc.freeze()
    if policy == "disable":
        gc.disable()
    else:
        gc.set_threshold(100_000, 50, 100)


def restore_gc() -> None:
    gc.enable()
    gc.unfreeze()
    gc.set_threshold(700, 10, 10)




class ThreadPriority:
    """SCHED_FIFO for the threads, named by prefix, that some library starts and that the loop
    depends on (Zenoh's receive and send runtimes: normal threads wait behind two real-time loops
    on two CPUs, and the link's delay and loss grow). Zenoh starts some only once a peer
    connects, so `apply` is called again from time to time; each thread is set once."""

    def __init__(self, priority: int, prefixes: tuple[str, ...],
                 what: str = "zenoh"):
        self.priority, self.prefixes, self.what = priority, prefixes, what
        self.done: set[int] = set()
        self.warning = ""

    def apply(self) -> int:
        """Raise the new matching threads; returns how many were raised now."""
        if self.priority <= 0 or self.warning:
            return 0
        raised = 0
        try:
            tids = os.listdir("/proc/self/task")
        except OSError:
            return 0
        for t in tids:
            tid = int(t)
            if tid in self.done:
                continue
            try:
                with open(f"/proc/self/task/{t}/comm") as f:
                    name = f.read().strip()
            except OSError:
                continue
            if not name.startswith(self.prefixes):
                continue
            self.done.add(tid)
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(self.priority))
                raised += 1
            except (PermissionError, OSError) as err:
                self.warning = (f"real-time priority {self.priority} for the {self.what} threads "
                                f"refused ({err}); the link will see more delay under load")
                return raised
        return raised
