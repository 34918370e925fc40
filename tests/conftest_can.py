"""Helpers shared by the CAN tests (imported explicitly, not a pytest plugin)."""

from __future__ import annotations

import time
import uuid

import can

from common.config import load_config
from common.errors import ActuatorError


def can_cfg(channel: str | None = None, **keys):
    """A config with these `can.*` keys; a double underscore is a dot (``sim__timeout_s=0.5``
    sets can.sim.timeout_s)."""
    sets = [f"can.channel={channel or 'test-' + uuid.uuid4().hex[:10]!r}".replace("'", '"')]
    for k, v in keys.items():
        k = k.replace("__", ".")
        sets.append(f"can.{k}={v!r}".replace("'", '"') if isinstance(v, str)
                    else f"can.{k}={str(v).lower() if isinstance(v, bool) else v}")
    return load_config(None, sets)


def drain(bus: can.BusABC, wait_s: float = 0.05) -> list[can.Message]:
    """Every frame a spy bus has seen, waiting `wait_s` for stragglers."""
    out = []
    end = time.time() + wait_s          # virtual timestamps are time.time()
    while True:
        m = bus.recv(timeout=0.005)
        if m is None:
            if time.time() > end:
                return out
            continue
        out.append(m)
        if m.timestamp > end:           # cyclic traffic never stops: cut at the deadline
            return out


def drive_until_fault(motor, u: float, limit_s: float = 3.0) -> str:
    """Command at about 1 kHz until a safe stop; the ActuatorError's message."""
    end = time.perf_counter() + limit_s
    while time.perf_counter() < end:
        try:
            motor.read()
            motor.command(u)
        except ActuatorError as err:
            return str(err)
        time.sleep(0.001)
    raise AssertionError(f"no safe stop within {limit_s} s; status {motor.status()}")


def run_for(motor, u: float, seconds: float) -> None:
    """A control loop at about 1 kHz: read (in `can.io_mode = "poll"` that receives), command."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        motor.read()
        motor.command(u)
        time.sleep(0.001)
