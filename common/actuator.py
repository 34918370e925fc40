"""The actuator seam: one interface for a simulated plant and for real motors over CAN.

A side's loop, every tick: ``fb = act.read()`` (newest measured position and velocity, in the
controller's units: deg, deg/s), compute, then ``act.command(u)`` (force units, held until the
next command). ``enable()`` before the first command, ``disable()`` on every exit path;
``close()`` is idempotent, disables first, and the object is a context manager.

Implementations are chosen by name from `ACTUATORS` (lazy imports), e.g. ``sim`` (the simulated
plant of `sim/`), and each motor protocol over CAN (`common.motors.protocols`).
"""

from __future__ import annotations

import functools
import importlib
from typing import Any, Callable, NamedTuple, Protocol, runtime_checkable

from common.errors import ActuatorError, ConfigError
from common.motors.protocols import PROTOCOLS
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
        command on meanwhile by itself; a simulated plant must be told (`sim.batch.actuator`)."""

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


# name -> "module:factory"; each factory takes (cfg, role) and returns an Actuator. Every motor
# protocol over CAN is one (`common.motors.protocols`, its description's `actuator`).
ACTUATORS: dict[str, str] = {
    "sim": "sim.batch.actuator:make_sim_actuator",
    **{name: f"{module}:PROTOCOL.actuator" for name, module in PROTOCOLS.items()},
}
# name -> "module:factory" of an actuator that is not a motor protocol and opens an arm's joints
# (joints > 1) as one object, each joint with its own configuration
ARMS: dict[str, str] = {"sim": "sim.batch.actuator:make_sim_actuator"}


def _protocol(kind: str) -> Any:
    """The description of motor protocol `kind`, or None for another actuator."""
    if kind not in PROTOCOLS:
        return None
    from common.motors import protocols
    return protocols.get(kind)


def check_actuator(kind: str, cfg: Any, role: str,
                   report: Callable[[str, str], None] | None = None) -> None:
    """The checks of actuator `kind` that enable nothing and send nothing (ConfigError or
    ActuatorError, one line): its configuration, and that its buses open. An unknown name lists
    the valid ones. A side runs it at start, before it waits for its peer with its actuator not
    yet opened (common.runtime.handshake), so such an error is not found only once the peer is
    there. `report(kind, detail)` puts an event on the side's stream (its log and its stderr): a
    check that passed says so there, e.g. ``report("registers checked", "...")``."""
    if kind not in ACTUATORS:
        raise ConfigError(f"actuator kind {kind!r} is not one of {', '.join(ACTUATORS)}")
    spec = _protocol(kind)
    if spec is None:
        return
    if getattr(cfg, "joints", 1) > 1 and spec.arm_check is not None:
        spec.arm_check(cfg, role)
    from common.motors.driver import check_buses_open, check_registers
    check_buses_open(cfg)
    check_registers(spec, cfg, role, report or (lambda kind, detail: None))


def _factory(target: str) -> Any:
    mod, attr = target.split(":")
    return functools.reduce(getattr, attr.split("."), importlib.import_module(mod))


def open_actuator(kind: str, cfg: Any, role: str) -> Actuator:
    """The actuator called `kind` for this side; an unknown name lists the valid ones."""
    try:
        target = ACTUATORS[kind]
    except KeyError:
        raise ConfigError(f"actuator kind {kind!r} is not one of {', '.join(ACTUATORS)}") from None
    if getattr(cfg, "joints", 1) == 1:
        return _factory(target)(cfg, role)
    # an arm (joints > 1): a protocol whose joints one object drives together (MIT: send all,
    # then collect; the bus-load check before any bus opens) opens them as one; any other kind
    # once per joint (each with that joint's configuration: its own plant, wall or operator,
    # its own can.* entries) behind `JointsActuator`. The simulated plant opens its joints as
    # one (`ARMS`: the lanes of one crate plant, one call a tick; docs/arm.md)
    spec = _protocol(kind)
    if spec is not None and spec.arm is not None:
        return spec.arm(cfg, role)
    if kind in ARMS:
        return _factory(ARMS[kind])(cfg, role)
    factory = _factory(target)
    from common.config import joint_configs
    opened: list[Any] = []
    try:
        for jc in joint_configs(cfg):
            opened.append(factory(jc, role))
    except BaseException:
        for a in opened:
            a.close()
        raise
    return JointsActuator(opened)


class JointsActuator(ActuatorBase):
    """The joints of an arm, one actuator each, as one actuator over arrays; the arm is one
    unit: a fault of any joint stops every joint (all disabled at once, then the fault raised)."""

    def __init__(self, joints: list[Any]):
        self.joints = joints
        self.name = "+".join(a.name for a in joints)
        self.fault = ""               # the first joint fault seen: the arm's

    def _stop(self, fault: str) -> None:
        if not self.fault:
            self.fault = fault
        self.disable()

    def enable(self) -> None:
        if self.fault:
            raise ActuatorError(self.fault)
        try:
            for a in self.joints:
                a.enable()
        except BaseException:
            self.disable()
            raise

    def read(self) -> Feedback:
        import numpy as np
        fbs = [a.read() for a in self.joints]
        if any(fb.fault for fb in fbs) and not self.fault:
            self._stop("; ".join(f"joint {i}: {fb.fault}" for i, fb in enumerate(fbs) if fb.fault))
        # one array call (this runs every tick); rows of the transposed copy are contiguous, as
        # the log's encoder needs
        x, v, tq = np.array([fb[:3] for fb in fbs]).T.copy()
        return Feedback(x, v, tq, max(fb.t_ns for fb in fbs), all(fb.fresh for fb in fbs),
                        self.fault)

    def command(self, u: Any) -> None:
        if self.fault:
            raise ActuatorError(self.fault)
        for i, (a, ui) in enumerate(zip(self.joints, u)):
            try:
                a.command(float(ui))
            except BaseException as err:
                self._stop(f"joint {i}: {err}")   # one joint's fault stops the whole arm
                if isinstance(err, ActuatorError):
                    raise ActuatorError(self.fault) from err
                raise

    def skipped(self, periods: int) -> None:
        for a in self.joints:
            a.skipped(periods)

    def start_experiment(self) -> None:
        for a in self.joints:
            start = getattr(a, "start_experiment", None)
            if start is not None:
                start()

    def truth(self) -> dict[str, Any] | None:
        import numpy as np
        ts = [a.truth() for a in self.joints]
        if any(t is None for t in ts):
            return None
        nan = float("nan")
        x, v, f, xh = np.array([(t["x"], t["v"], t["f_ext"], t.get("x_h", nan)) for t in ts]).T.copy()
        # a slave has no operator target: one NaN, which the log leaves out
        return {"x": x, "v": v, "f_ext": f, "x_h": xh if xh[0] == xh[0] else nan}

    def disable(self) -> None:
        err: BaseException | None = None
        for a in self.joints:           # every joint, whatever one of them raises
            try:
                a.disable()
            except Exception as e:  # noqa: BLE001 - the others must still be disabled
                err = err or e
        if err is not None:
            raise err

    def _release(self) -> None:
        for a in self.joints:
            a.close()

    def status(self) -> dict[str, Any]:
        return {f"joint{i}": a.status() for i, a in enumerate(self.joints) if hasattr(a, "status")}
