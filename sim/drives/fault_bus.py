"""A python-can interface that fails as a real CAN bus does, `can.interface = "teleop_fault"`:
python-can's `virtual` and `udp_multicast` buses never fail, so the one-line error of each CAN
failure (`common.motors.driver.bus_fix`) is tested on this one. The channel names the failure:

- ``missing``: opening fails as socketcan's does for an interface that does not exist
  (``OSError`` ENODEV, "No such device");
- ``down``: every send fails with ENETDOWN ("Network is down"), as on an interface not up;
- ``enobufs``: every send fails with ENOBUFS, a full transmit queue (nothing acknowledges);
- ``busoff``: the first send goes out, then the controller reports bus-off (an error frame
  with CAN_ERR_BUSOFF, as socketcan delivers it) and every later send fails with ENETDOWN;
- ``silent``: every send goes out and nothing ever answers (no power, a cut cable).

Anything after a ``:`` in the channel is free (a test's own name). Frames sent are counted in
`sent` of the bus.
"""

from __future__ import annotations

import errno
import time
from collections import deque
from typing import Any

import can

INTERFACE = "teleop_fault"
FAULTS = ("missing", "down", "enobufs", "busoff", "silent")
CAN_ERR_BUSOFF = 0x040          # linux/can/error.h: the error class of a bus-off


class FaultBus(can.BusABC):
    """The bus of a `teleop_fault` channel (see the module doc)."""

    def __init__(self, channel: Any = None, **kwargs: Any) -> None:
        self.fault = str(channel).split(":", 1)[0]
        if self.fault not in FAULTS:
            raise can.CanInitializationError(f"{INTERFACE} channel {channel!r}: the failure must "
                                             f"be one of {', '.join(FAULTS)}")
        if self.fault == "missing":
            raise OSError(errno.ENODEV, "No such device")
        self.sent = 0
        self._queue: deque[can.Message] = deque()
        self.channel_info = f"{INTERFACE}:{channel}"
        super().__init__(channel=channel, **{k: v for k, v in kwargs.items()
                                             if k in ("can_filters", "state")})

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.fault == "down" or (self.fault == "busoff" and self.sent > 0):
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
        if self.fault == "enobufs":
            raise can.CanOperationError("Failed to transmit: No buffer space available",
                                        errno.ENOBUFS)
        self.sent += 1
        if self.fault == "busoff":
            self._queue.append(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                                           is_extended_id=False, data=bytes(8),
                                           timestamp=time.time()))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._queue and timeout:
            time.sleep(min(timeout, 0.001))
        return (self._queue.popleft() if self._queue else None), False
