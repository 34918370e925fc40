"""What one side sends the other every sample, and the status bits beside it.

The control core builds a `Packet`; the transport encodes it (`transport.wire`) with the
`FLAG_*` bits in the message's ``flags`` word. Both take them from here, so neither pulls in
the other.
"""

from __future__ import annotations

from typing import Any, NamedTuple


class Packet(NamedTuple):
    """A side's state of one sample: measured position and velocity, its force value ``u_f``,
    and three values of the delay mode that runs (`common.control.coupling.ModeSpec.aux_names`
    names them per mode; 0 where the mode sends none)."""
    x1: Any
    x2: Any
    u_f: Any
    a0: Any = 0.0
    a1: Any = 0.0
    a2: Any = 0.0


class Received(NamedTuple):
    """A remote state as the link delivers it."""
    packet: Packet
    seq: int
    send_ns: int          # remote's monotonic_ns at send (meaningful locally only if shared clock)
    age_s: float          # how old the values are now
    flags: int
    delivered_ns: int     # local monotonic_ns at which it became available
    gap: int              # remote messages skipped between the previous newest and this one
    epoch: int = 0        # the remote process's epoch (a change: the other side restarted)


# status bits of a message's `flags` word (docs/wire.md)
FLAG_SAFE = 1 << 0              # the sender is in safe mode (its command is not the law's)
FLAG_REMOTE_TIMEOUT = 1 << 1    # the sender has not heard from its remote within link.timeout_ms
FLAG_HELLO = 1 << 2             # no state: the sender's actuator is not on yet (the start handshake)
FLAG_STOPPING = 1 << 16         # the sender ends its run; the receiver ends too, without alarm
FLAG_FAULT = 1 << 17            # the sender stopped on a fault of its own; the receiver stops at once

# bits 18-22: with FLAG_FAULT, what the fault was (`FAULT_KINDS`; 0 = another actuator fault)
FAULT_SHIFT = 18
FAULT_MASK = 0x1F
FAULT_OTHER, FAULT_TEMPERATURE, FAULT_NO_REPLY, FAULT_POSITION_LIMIT, FAULT_VELOCITY_LIMIT, \
    FAULT_DRIVE_ERROR, FAULT_BUS_ERROR, FAULT_HOST_WATCHDOG, FAULT_INSTABILITY, \
    FAULT_BAD_COMMAND = range(10)
FAULT_KINDS = {
    FAULT_OTHER: "motor fault", FAULT_TEMPERATURE: "over temperature",
    FAULT_NO_REPLY: "no reply from the drive", FAULT_POSITION_LIMIT: "position limit",
    FAULT_VELOCITY_LIMIT: "velocity limit", FAULT_DRIVE_ERROR: "drive error",
    FAULT_BUS_ERROR: "CAN bus errors", FAULT_HOST_WATCHDOG: "host watchdog (loop stalled)",
    FAULT_INSTABILITY: "instability guard", FAULT_BAD_COMMAND: "non-finite command",
}

# bits 24-31 carry the sender's loop deadline number mod 256 (the playout buffer reads it)
TICK_SHIFT = 24
TICK_MASK = 0xFF


def tick_flags(tick: int) -> int:
    """The `flags` bits that carry a sender's loop deadline number."""
    return (tick & TICK_MASK) << TICK_SHIFT


def fault_flags(kind: int) -> int:
    """The `flags` bits that announce a fault of `kind` (`FAULT_KINDS`)."""
    return FLAG_FAULT | ((kind & FAULT_MASK) << FAULT_SHIFT)


def fault_kind(flags: int) -> int | None:
    """The fault kind a `flags` word announces, or None when it announces none."""
    return (flags >> FAULT_SHIFT) & FAULT_MASK if flags & FLAG_FAULT else None
