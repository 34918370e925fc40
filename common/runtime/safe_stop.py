"""The loop's end on a fault, and its hold before the disable (docs/safety.md).

`FaultStop` is what a side does once it has a fault of its own: it stops commanding its law,
publishes its last state with the fault flag and kind for `runtime.fault_linger_s`, then ends.
A motor that faulted is already off (the driver's safe stop); after the instability guard the
motor is fine and is held instead (`common.control.stop_hold`). `hold_before_disable` is the
common end of every other stop: the joint held where it is for `runtime.stop_hold_s`, then the
shell disables it. Both tick on the loop's pacer, so they keep its period.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from common.config import Config
from common.control import stop_hold as sh
from common.errors import ActuatorError
from common.packet import FLAG_SAFE, Packet, fault_flags, tick_flags
from common.runtime import faults as ft


class FaultStop:
    """A side's own fault, announced to its peer for a few ticks before it ends."""

    def __init__(self, cfg: Config, role: str, err: ActuatorError, packet: Packet, x1: float):
        self.reason = ft.own_reason(role, str(err))
        self.flags = FLAG_SAFE | fault_flags(ft.classify(str(err)))
        # the position as sent, no velocity and no force: the receiver's plausibility bounds
        # (link.max_remote_*) must not drop the announcement of a fault whose last state, an
        # oscillation's or a diverged estimator's, is beyond them
        zero = packet.x1 * 0.0                  # a float, or an arm's array over its joints
        self.packet = Packet(packet.x1, zero, zero)
        self.motor_ok = isinstance(err, ft.SafetyStop)
        self.hp = sh.hold_params(cfg, x1)
        self.left = max(1, int(round(cfg.runtime.fault_linger_s / cfg.runtime.period_s)))

    def tick(self, act: Any, link: Any, tick: int) -> bool:
        """One tick of the announcement; True once it is over."""
        if self.motor_ok:
            self.hold(act)
        link.publish(self.packet, self.flags | tick_flags(tick))
        self.left -= 1
        return self.left <= 0

    def hold(self, act: Any) -> None:
        fb = act.read()
        try:
            act.command(sh.hold_command(self.hp, fb.position, fb.velocity))
        except ActuatorError:
            self.motor_ok = False        # it faulted meanwhile: it is off, nothing to hold


def hold_before_disable(cfg: Config, act: Any, pacer: Any) -> dict[str, Any]:
    """Hold the joint where it is for `runtime.stop_hold_s`; how far it moved meanwhile."""
    fb = act.read()
    hp = sh.hold_params(cfg, fb.position)
    drop = 0.0
    done = 0
    try:
        for _ in range(hp.ticks):
            pacer.wait()
            fb = act.read()
            drop = max(drop, float(np.max(sh.hold_drop(hp, fb.position))))
            act.command(sh.hold_command(hp, fb.position, fb.velocity))
            done += 1
    except ActuatorError as err:
        return {"s": done * cfg.runtime.period_s, "max_drop_deg": drop, "error": str(err)}
    return {"s": done * cfg.runtime.period_s, "max_drop_deg": drop if math.isfinite(drop) else None,
            "held": drop <= hp.max_drop_deg}
