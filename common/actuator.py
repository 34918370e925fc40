"""The actuator seam: one interface for a simulated plant and for real motors over CAN.

A side's loop, every tick: ``fb = act.read()`` (newest measured position and velocity, in the
controller's units: deg, deg/s), compute, then ``act.command(u)`` (force units, held until the
next command). ``enable()`` before the first command, ``disable()`` on every exit path;
``close()`` is idempotent, disables first, and the object is a context manager.

Implementations are chosen by name from `ACTUATORS` (lazy imports), e.g. ``sim`` (the simulated
plant of `sim/`), and the CAN drivers.
"""

from __future__ import annotations

import importlib
from typing import Any, NamedTuple, Protocol, runtime_checkable

from common.errors import ConfigError
from common.runtime.signals import exit_path


class Feedback(NamedTuple):
    """One reading of an actuator, in controller units."""
    position: float          # deg
    velocity: float          # deg/s
    torque: float            # force units the drive reports (nan if it reports none)
    t_ns: int                # when the reading was taken (time.perf_counter_ns domain)
    fresh: bool              # a new reply since the previous read
    fault: str = ""          # empty, or why the actuator is in fault


@runtime_checkable
class Actuator(Protocol):
    """What a side needs of its motor."""
    name: str

    def enable(self) -> None: ...
    def read(self) -> Feedback: ...
    def command(self, u: float) -> None: ...
    def disable(self) -> None: ...
    def close(self) -> None: ...

    def truth(self) -> dict[str, float] | None:
        """True state and external force where known (simulated plants), else None."""
        ...


class ActuatorBase:
    """Context-manager and idempotent-close plumbing shared by implementations."""
    name = "actuator"
    _closed = False

    def __enter__(self) -> "ActuatorBase":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def truth(self) -> dict[str, float] | None:
        return None

    def skipped(self, periods: int) -> None:
        """The loop missed `periods` deadlines since the last command. A real motor kept that
        command on meanwhile by itself; a simulated plant must be told (`sim.actuator`)."""

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with exit_path():           # a repeated SIGTERM must not cut the disable short
            try:
                self.disable()
            finally:
                self._release()

    def _release(self) -> None:
        """Free resources (bus, threads) after the final disable."""


# name -> "module:factory"; each factory takes (cfg, role) and returns an Actuator
ACTUATORS: dict[str, str] = {
    "sim": "sim.actuator:make_sim_actuator",
    "mit": "common.motors.driver:make_mit_actuator",
    "odrive": "common.motors.driver:make_odrive_actuator",
}


def open_actuator(kind: str, cfg: Any, role: str) -> Actuator:
    """The actuator called `kind` for this side; an unknown name lists the valid ones."""
    try:
        target = ACTUATORS[kind]
    except KeyError:
        raise ConfigError(f"actuator kind {kind!r} is not one of {', '.join(ACTUATORS)}") from None
    mod, fn = target.split(":")
    return getattr(importlib.import_module(mod), fn)(cfg, role)
