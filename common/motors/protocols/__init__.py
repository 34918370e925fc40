"""Motor protocols over CAN: one package each, described to the rest by one `Protocol`.

A protocol's package (``common/motors/protocols/NAME/``) holds its codec, its driver, its
bus-load figures, what `teleop can scan`, `zero`, `check` and `regs` do with it, its config keys
and its simulated drive's frame handling; its ``__init__`` defines ``PROTOCOL``, a `Protocol`
whose callables import the rest when they are called. `PROTOCOLS` names each package: adding a
protocol is its package and one line there. Code outside the packages asks `get(name)` and never
compares a protocol's name (tests/test_protocol_literals.py checks it).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Callable

from common.errors import ConfigError

# name (actuator.kind, --protocol) -> its package, imported on first use
PROTOCOLS: dict[str, str] = {
    "mit": "common.motors.protocols.mit",
    "odrive": "common.motors.protocols.odrive",
}
DEFAULT = next(iter(PROTOCOLS))     # what `teleop can …` speaks without actuator.kind or --protocol
BROADCAST = -1                      # a simulated drive's `route` of a frame every drive takes


@dataclass(frozen=True)
class Protocol:
    """What the rest of teleop knows of a protocol. `cfg` is a `common.config.Config`, `c` its
    `CanConfig`, `bus` an open python-can bus, `args` the command's parsed arguments."""
    name: str
    title: str                                      # in messages: "MIT", "ODrive"
    summary: str                                    # one line for --help
    id_key: str                                     # the can.* key naming a drive on its bus
    actuator: Callable[[Any, str], Any]             # (cfg, role) -> one joint's Actuator
    joint_frames: Callable[[Any], tuple]            # (c) -> busload.FrameSpec per tick
    fd_capable: Callable[[Any], bool]               # (c) -> the drive speaks CAN FD
    load_table: Callable[[], tuple]                 # rows of docs/can-arms.md: (name, frames, fd)
    scan_arguments: Callable[[Any], None]           # (parser) -> its `teleop can scan` options
    scan: Callable[[Any, Any, Any], tuple[str, list[dict]]]   # (bus, cfg, args) -> (what, found)
    # (bus, cfg, wait_s, write) -> (position rad before, report); write: set the drive's zero
    # (a protocol that cannot leaves "after_rad" out, and the command prints the config's offset)
    zero: Callable[[Any, Any, float, bool], tuple[float, dict]]
    # (cfg) -> (drive's values, one line per mismatch, a warning or "") before any enable;
    # None when this drive has no registers to read
    check_registers: Callable[[Any], tuple[dict, list[str], str] | None]
    keys: Callable[[], type]                        # its [can] keys: a frozen dataclass
    check_keys: Callable[[Any], None]               # (c) -> ConfigError for its own keys
    drive: Callable[[], type]                       # the simulated drive's frame handling (a mixin)
    disable_frames: Callable[[Any], list]           # (c) -> the frames that disable the drive
    drive_watchdog_s: Callable[[Any], float]        # (c) -> the drive's own watchdog (0: none)
    motor_file: str                                 # deploy/'s shipped master file for it
    arm: Callable[[Any, str], Any] | None = None    # (cfg, role) -> all joints as one Actuator
    arm_check: Callable[[Any, str], None] | None = None   # (cfg, role) before anything opens
    regs: Callable[[Any, Any], int] | None = None   # (args, cfg) -> `teleop can regs` exit code
    # `teleop can set-id`: (parser) -> its options; (args, one joint's cfg) -> exit code; None
    # for a protocol whose drives take no id over CAN (`no_set_ids` says what sets it instead)
    set_ids_arguments: Callable[[Any], None] | None = None
    set_ids: Callable[[Any, Any], int] | None = None
    no_set_ids: str = ""
    # (c) -> `measurement.fields`: the reply fields a side's position and velocity come through
    # (the simulator's model of a pair on these drives); "none": not quantised
    reply_fields: Callable[[Any], str] = lambda c: "none"


def on_use(module: str, name: str) -> Callable[..., Any]:
    """A `Protocol` callable that imports `module` when it is called, then calls its `name`
    with the same arguments (a class: an instance), so a package loads its parts on first use."""
    def call(*args: Any, **kwargs: Any) -> Any:
        return getattr(importlib.import_module(module), name)(*args, **kwargs)
    call.__name__ = call.__qualname__ = name
    return call


def loaded(module: str, name: str) -> Callable[[], Any]:
    """A `Protocol` callable that imports `module` when it is called and returns its `name`
    (the `keys` and `drive` classes)."""
    def get() -> Any:
        return getattr(importlib.import_module(module), name)
    get.__name__ = get.__qualname__ = name
    return get


def names() -> tuple[str, ...]:
    return tuple(PROTOCOLS)


def get(name: str) -> Protocol:
    """The protocol called `name`; an unknown name lists the valid ones."""
    try:
        module = PROTOCOLS[name]
    except KeyError:
        raise ConfigError(f"CAN protocol {name!r} is not one of {', '.join(PROTOCOLS)}") from None
    return importlib.import_module(module).PROTOCOL


def every() -> list[Protocol]:
    return [get(n) for n in PROTOCOLS]
