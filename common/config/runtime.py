"""`[sim]` (the in-process simulator), `[runtime]` (the master and slave processes) and
`[actuator]` (what a side drives: the simulated plant, or a motor protocol over CAN)."""

from __future__ import annotations

from dataclasses import dataclass

from common.config.fields import fld
from common.motors.protocols import PROTOCOLS          # the table only, nothing imported

ACTUATOR_KINDS = ("sim", *PROTOCOLS)


@dataclass(frozen=True)
class SimConfig:
    """The in-process simulator."""
    duration_s: float = fld(20.0, "simulated time (s)", lo=0.0, lo_open=True)
    dt_s: float = fld(0.001, "control period (s)", lo=0.0, lo_open=True)
    integrator: str = fld("rk4", "plant integrator between samples", choices=("rk4", "euler"))
    substeps: int = fld(2, "integrator sub-steps per control sample", lo=1)
    seed: int = fld(0, "seed of the simulator's own randomness", lo=0)


@dataclass(frozen=True)
class RuntimeConfig:
    """The master and slave processes."""
    period_s: float = fld(0.001, "control period of the loop (s)", lo=1e-5, hi=1.0)
    duration_s: float = fld(20.0, "experiment time to run once coupled (s); 0 = until stopped",
                            lo=0.0)
    wait_for_peer_s: float = fld(30.0, "give up if the other side is not heard within this (s)",
                                 lo=0.0, lo_open=True)
    ramp_s: float = fld(0.2, "coupling gains ramp in over this time (s)", lo=0.0)
    safe_damping: float = fld(0.05, "safe mode: local damping (force per deg/s)", lo=0.0)
    hold_stiffness: float = fld(0.5, "slave safe mode: stiffness toward the held position "
                                     "(force per deg)", lo=0.0)
    linger_s: float = fld(0.3, "after the experiment ends, keep publishing this long (s) so the "
                               "other side sees the stop flag", lo=0.0)
    fault_linger_s: float = fld(0.02, "after a fault of its own, a side publishes the fault flag "
                                      "this long (s) before it ends", lo=0.0)
    guard_window_s: float = fld(0.2, "instability guard: the window its measures average over "
                                     "(s); 0 = no guard", lo=0.0)
    guard_saturation_fraction: float = fld(0.5, "instability guard: stop when the command is "
                                                "saturated more than this share of the window",
                                           lo=0.0, hi=1.0, lo_open=True)
    guard_oscillation_fraction: float = fld(0.25, "instability guard: stop when the RMS of the "
                                                  "command's high-passed part, while it "
                                                  "alternates, exceeds this share of u_max",
                                            lo=0.0, lo_open=True)
    stop_hold_s: float = fld(0.0, "before the actuator is disabled at the end of a run, hold the "
                                  "joint where it is (hold_stiffness, safe_damping) this long (s)",
                             lo=0.0)
    stop_max_drop_deg: float = fld(2.0, "during the stop hold, warn when the joint moves more than "
                                        "this from where it was held (deg)", lo=0.0, lo_open=True)
    rt_priority: int = fld(10, "SCHED_FIFO priority of the loop thread (0 = do not ask)", lo=0, hi=99)
    cpu: int = fld(-1, "pin the process to this CPU (-1 = no pinning)", lo=-1)
    lock_memory: bool = fld(True, "mlockall the process memory when allowed")
    gc: str = fld("freeze", "garbage collector during the loop", choices=("freeze", "disable", "default"))
    spin_us: float = fld(0.0, "busy-wait at most this much (µs) before each deadline for a "
                         "sharp wake-up (0 = sleep to the deadline: on a quiet host the wake-up "
                         "is 20-40 µs late, steadily, and the spin costs ~0.04 of a core; "
                         "docs/design.md, the loop)", lo=0.0)
    spin_adaptive: bool = fld(True, "busy-wait only the sleep's measured wake-up latency (a "
                              "running 98th percentile, at most spin_us) instead of all of it")
    align_ticks: bool = fld(True, "put the deadlines on multiples of the period of "
                            "CLOCK_MONOTONIC, so two processes on one host tick together "
                            "and each sees the other's previous sample, every tick")
    switch_interval_s: float = fld(1e-4, "sys.setswitchinterval: how soon the loop thread gets "
                                         "the GIL back from the logger", lo=1e-6)
    log_dir: str = fld("out/logs", "where the MCAP log of each process goes")
    log_flush_interval_s: float = fld(0.5, "close an MCAP chunk this often (bounds the loss on a "
                                           "crash)", lo=0.01)
    log_queue: int = fld(20000, "messages the log queue holds before it drops (counted)", lo=100)


@dataclass(frozen=True)
class ActuatorConfig:
    """Which actuator a side drives."""
    kind: str = fld("sim", "sim (the simulated plant), or the protocol of a motor over CAN "
                    "(common.motors.protocols)", choices=ACTUATOR_KINDS)
