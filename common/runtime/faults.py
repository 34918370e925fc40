"""A side's own faults and its peer's, as the loop passes them on (docs/safety.md).

A fault of this side (an `ActuatorError` from its actuator, or the instability guard) is
announced to the other side in the packet's flags (`common.packet.fault_flags`) with its kind,
for `runtime.fault_linger_s`, before the side ends; the other side ends at once on that flag,
with a reason naming the faulted side and the kind. Both then exit with the motor-fault code.
Pure functions of strings and flags; the loop calls them.
"""

from __future__ import annotations

from typing import Any

from common.errors import ActuatorError
from common.packet import (FAULT_BAD_COMMAND, FAULT_BUS_ERROR, FAULT_DRIVE_ERROR,
                           FAULT_HOST_WATCHDOG, FAULT_INSTABILITY, FAULT_KINDS, FAULT_NO_REPLY,
                           FAULT_OTHER, FAULT_POSITION_LIMIT, FAULT_TEMPERATURE,
                           FAULT_VELOCITY_LIMIT)


class SafetyStop(ActuatorError):
    """The side stopped its motor on purpose (the instability guard): the motor is fine, the
    motion was not."""


# (words in the driver's reason, kind), first match wins: the temperature before the drive's
# own codes, since a drive reports over-temperature as one of its fault codes
_KIND_WORDS: tuple[tuple[tuple[str, ...], int], ...] = (
    (("instability guard",), FAULT_INSTABILITY),
    (("temperature",), FAULT_TEMPERATURE),
    (("replies missed", "no answer", "no encoder estimate", "no reply"), FAULT_NO_REPLY),
    (("soft limits",), FAULT_POSITION_LIMIT),
    (("max_velocity_rad_s",), FAULT_VELOCITY_LIMIT),
    (("drive status", "drive error", "axis error", "active errors", "axis left",
      "drive reports disabled"), FAULT_DRIVE_ERROR),
    (("bus errors", "bus thread", "bus receive", "cannot be opened"), FAULT_BUS_ERROR),
    (("no command for", "watchdog"), FAULT_HOST_WATCHDOG),
    (("non-finite command",), FAULT_BAD_COMMAND),
)


def classify(reason: str) -> int:
    """The fault kind (`common.packet.FAULT_KINDS`) a fault's one-line reason names."""
    text = reason.lower()
    for words, kind in _KIND_WORDS:
        if any(w.lower() in text for w in words):
            return kind
    return FAULT_OTHER


class SideFault(ActuatorError):
    """A side's run ended on a fault (its own or its peer's); the message is already worded
    "<side>: motor fault: <kind> (...)", so the exit line adds nothing to it."""
    worded = True


def own_reason(role: str, reason: str) -> str:
    """This side's fault as its summary and exit line give it: "<role>: motor fault: <kind>
    (<the actuator's reason>)" ("bus fault" for the bus's errors), or "<role>: instability
    guard: ..." as the guard words it."""
    kind = classify(reason)
    if kind == FAULT_INSTABILITY:
        return reason if reason.startswith(f"{role}: ") else f"{role}: {reason}"
    detail = reason[len(role) + 2:] if reason.startswith(f"{role}: ") else reason
    what = "bus fault" if kind == FAULT_BUS_ERROR else "motor fault"     # the bus, not the motor
    return f"{role}: {what}: {FAULT_KINDS[kind]} ({detail})"


def peer_name(params: Any) -> str:
    """The other side's name from a side's parameters (an arm's: a tuple over its joints)."""
    p = params[0] if isinstance(params, tuple) else params
    return p.role.peer


def peer_reason(peer: str, kind: int) -> str:
    """Why this side stops when its peer announced a fault of `kind`."""
    name = FAULT_KINDS.get(kind, FAULT_KINDS[FAULT_OTHER])
    what = name if kind == FAULT_INSTABILITY else f"motor fault: {name}"
    return f"{peer}: {what} (announced by the other side)"
