"""`teleop can scan`: which motors answer on a CAN bus.

MIT: each id in the range gets one harmless request — Damiao a state refresh on 0x7FF, other
vendors the disable frame (FD; a scan therefore disables any motor it finds) — and the reply is
matched by the profile's rules, on `can.reply_id` when it is set (a drive whose MST_ID is not the
profile's default), else on the profile's reply id. ODrive: listen for heartbeats.
"""

from __future__ import annotations

import argparse
import json
import time

from common.errors import ConfigError

from common.motors import mit, odrive as od
from common.motors.cli_common import add_bus_arguments, config_from, protocol_of
from common.motors.driver import mit_profile, open_bus, to_message


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--first-id", type=int, default=1, help="MIT: first motor id (default 1)")
    p.add_argument("--last-id", type=int, default=16, help="MIT: last motor id (default 16)")
    p.add_argument("--wait-s", type=float, default=0.01, help="MIT: wait per id for its reply")
    p.add_argument("--listen-s", type=float, default=0.5,
                   help="ODrive: how long to listen for heartbeats")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def mit_request(bus, prof: mit.MitProfile, mid: int, reply_id: int, req, wait_s: float
                ) -> tuple[int, mit.MitFeedback] | None:
    """Send `req` to motor `mid` and wait for its state reply: (arbitration id, feedback)."""
    while bus.recv(timeout=0.0) is not None:
        pass
    bus.send(to_message(req))
    end = time.perf_counter() + wait_s
    while (left := end - time.perf_counter()) > 0:
        m = bus.recv(timeout=left)
        if m is None or m.is_error_frame or m.is_remote_frame:
            continue
        data = bytes(m.data)
        if mit.reply_matches(prof, mid, reply_id, m.arbitration_id, data) and \
                mit.dm_parse_service(data) is None:
            return m.arbitration_id, mit.unpack_reply(prof, data)
    return None


def harmless_request(prof: mit.MitProfile, mid: int):
    """A frame that makes motor `mid` reply without moving: Damiao's refresh on 0x7FF, else the
    disable frame."""
    return mit.dm_refresh(mid) if prof.vendor == "damiao" else \
        mit.special_frame(prof, mid, mit.DISABLE)


def scan_mit(bus, cfg, first: int, last: int, wait_s: float) -> list[dict]:
    prof = mit_profile(cfg.can)
    found = []
    for mid in range(first, last + 1):
        reply_id = cfg.can.reply_id if cfg.can.reply_id >= 0 else prof.reply_id(mid)
        got = mit_request(bus, prof, mid, reply_id, harmless_request(prof, mid), wait_s)
        if got is not None:
            arb, fb = got
            found.append({"motor_id": mid, "reply_id": arb,
                          "status": fb.status, "position_rad": round(fb.p, 4),
                          "temperature_c": fb.temperature_c, "error": fb.error,
                          "fault": mit.describe_fault(prof, fb, False)})
    return found


def scan_odrive(bus, cfg, listen_s: float) -> list[dict]:
    seen: dict[int, dict] = {}
    end = time.perf_counter() + listen_s
    while (left := end - time.perf_counter()) > 0:
        m = bus.recv(timeout=left)
        if m is None or m.is_error_frame or m.is_remote_frame or len(m.data) < 8:
            continue
        node, cmd = od.split_id(m.arbitration_id)
        if cmd == od.Cmd.HEARTBEAT and not m.is_extended_id:
            hb = od.decode_heartbeat(bytes(m.data), cfg.can.odrive_firmware)
            seen[node] = {"node_id": node, "axis_state": hb.axis_state,
                          "axis_error": f"0x{hb.axis_error:08X}",
                          "errors": od.error_names(hb.axis_error, cfg.can.odrive_firmware)}
    return [seen[n] for n in sorted(seen)]


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    proto = protocol_of(args, cfg)
    if not 0 <= args.first_id <= args.last_id <= 0x7FF:
        raise ConfigError(f"--first-id {args.first_id} / --last-id {args.last_id}: need "
                          f"0 ≤ first ≤ last ≤ 2047")
    bus = open_bus(cfg.can)
    try:
        if proto == "mit":
            found = scan_mit(bus, cfg, args.first_id, args.last_id, args.wait_s)
        else:
            found = scan_odrive(bus, cfg, args.listen_s)
    finally:
        bus.shutdown()
    where = f"{cfg.can.interface}:{cfg.can.channel}"
    if args.json:
        print(json.dumps({"bus": where, "protocol": proto, "profile": cfg.can.profile,
                          "found": found}))
    else:
        what = (f"MIT ({cfg.can.profile}) ids {args.first_id}..{args.last_id}" if proto == "mit"
                else f"ODrive heartbeats for {args.listen_s} s")
        print(f"scan of {where}, {what}: {len(found)} found")
        for f in found:
            print("  " + "  ".join(f"{k}={v}" for k, v in f.items()))
    return 0 if found else 1
