"""The project's small exception tree.

Each error also inherits the builtin that fits, so callers can catch either. Messages name the
thing, the value and the limit, and say what to do next.
"""


class TeleopError(Exception):
    """Root of every error this project raises on purpose."""


class ConfigError(TeleopError, ValueError):
    """A configuration key or value is wrong (unknown key, bad type, out of range)."""


class LinkError(TeleopError, ConnectionError):
    """The network link to the other side could not be set up or failed."""


class LinkTimeout(LinkError, TimeoutError):
    """The other side has not been heard from for too long."""


class ActuatorError(TeleopError, RuntimeError):
    """A motor or simulated plant failed, stopped answering or reported a fault."""


class BusError(ActuatorError):
    """A CAN bus failed (it cannot be opened, it is down, its transmit queue is full, it went
    bus-off): the bus, not the motor. Worded "bus fault"; the message says what to do."""
    what = "bus fault"


class LogError(TeleopError, OSError):
    """An MCAP log could not be written or read."""
