"""What `teleop can scan` and `zero` do on an ODrive bus (the commands are `common.motors.cli_*`).

Scan: listen for heartbeats. Zero: nothing is written to the drive; the present encoder estimate
is read, and the command prints the `can.zero_offset_deg` that makes it read 0.
"""

from __future__ import annotations

import argparse
import math

from common.errors import ActuatorError
from common.motors.driver import frames_within, to_message
from common.motors.protocols.odrive import codec as od


def scan_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen-s", type=float, default=0.5,
                   help="ODrive: how long to listen for heartbeats")


def scan(bus, cfg, args: argparse.Namespace) -> tuple[str, list[dict]]:
    seen: dict[int, dict] = {}
    for m in frames_within(bus, args.listen_s):
        if len(m.data) < 8:
            continue
        node, cmd = od.split_id(m.arbitration_id)
        if cmd == od.Cmd.HEARTBEAT and not m.is_extended_id:
            hb = od.decode_heartbeat(bytes(m.data), cfg.can.odrive_firmware)
            seen[node] = {"node_id": node, "axis_state": hb.axis_state,
                          "axis_error": f"0x{hb.axis_error:08X}",
                          "errors": od.error_names(hb.axis_error, cfg.can.odrive_firmware)}
    return f"ODrive heartbeats for {args.listen_s} s", [seen[n] for n in sorted(seen)]


def zero(bus, cfg, wait_s: float, write: bool) -> tuple[float, dict]:
    """The position now; CANSimple has no zero to set, so nothing is written either way."""
    node = cfg.can.node_id
    wait_s = max(wait_s, 0.05)
    bus.send(to_message(od.request(node, od.Cmd.GET_ENCODER_ESTIMATES)))
    for m in frames_within(bus, wait_s):
        if len(m.data) < 8:
            continue
        n, cmd = od.split_id(m.arbitration_id)
        if n == node and cmd == od.Cmd.GET_ENCODER_ESTIMATES:
            pos = od.decode_encoder_estimates(bytes(m.data))[0] * 2 * math.pi
            return pos, {"before_rad": round(pos, 5)}
    raise ActuatorError(f"odrive node {node}: no Encoder_Estimates within {wait_s} s")
