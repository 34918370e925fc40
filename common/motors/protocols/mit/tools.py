"""What `teleop can scan`, `zero` and `regs` do on an MIT bus (the commands are
`common.motors.cli_*`; this is the protocol's part).

Scan: each id in the range gets one harmless request — Damiao a state refresh on 0x7FF, other
vendors the disable frame (FD; a scan therefore disables any motor it finds) — and the reply is
matched by the profile's rules, on `can.reply_id` when it is set (a drive whose MST_ID is not the
profile's default), else on the profile's reply id. Zero: the drive is disabled (FD), then sent
the zero-position frame (FE, CAN.md §1.5), and read back with a harmless request; the new
position must read 0 (within the position field's resolution). Regs: a Damiao drive's registers
over 0x7FF beside what the config needs (`registers`); only with `--write` is anything written.
"""

from __future__ import annotations

import argparse
import json
import time

from common.errors import ActuatorError, ConfigError
from common.motors.driver import bus_faults, frames_within, open_bus, send_request, to_message
from common.motors.protocols.mit import codec as mit, registers as regs
from common.motors.protocols.mit.keys import mit_profile, mit_reply_id


def scan_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--first-id", type=int, default=1, help="MIT: first motor id (default 1)")
    p.add_argument("--last-id", type=int, default=16, help="MIT: last motor id (default 16)")
    p.add_argument("--wait-s", type=float, default=0.01, help="MIT: wait per id for its reply")


def mit_request(bus, prof: mit.MitProfile, mid: int, reply_id: int, req, wait_s: float
                ) -> tuple[int, mit.MitFeedback] | None:
    """Send `req` to motor `mid` and wait for its state reply: (arbitration id, feedback)."""
    send_request(bus, req)
    for m in frames_within(bus, wait_s):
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


def scan(bus, cfg, args: argparse.Namespace) -> tuple[str, list[dict]]:
    first, last = args.first_id, args.last_id
    if not 0 <= first <= last <= 0x7FF:
        raise ConfigError(f"--first-id {first} / --last-id {last}: need 0 ≤ first ≤ last ≤ 2047")
    prof = mit_profile(cfg.can)
    found = []
    for mid in range(first, last + 1):
        reply_id = cfg.can.reply_id if cfg.can.reply_id >= 0 else prof.reply_id(mid)
        got = mit_request(bus, prof, mid, reply_id, harmless_request(prof, mid), args.wait_s)
        if got is not None:
            arb, fb = got
            found.append({"motor_id": mid, "reply_id": arb,
                          "status": fb.status, "position_rad": round(fb.p, 4),
                          "temperature_c": fb.temperature_c, "error": fb.error,
                          "fault": mit.describe_fault(prof, fb, False)})
    return f"MIT ({cfg.can.profile}) ids {first}..{last}", found


def _position(bus, prof, mid, reply_id, wait_s) -> float:
    got = mit_request(bus, prof, mid, reply_id, harmless_request(prof, mid), wait_s)
    if got is None:
        raise ActuatorError(f"motor id 0x{mid:02X}: no reply on 0x{reply_id:X} within {wait_s} s "
                            f"(check power, wiring, termination, ids, can.reply_id and "
                            f"can.profile; `teleop can scan` lists the ids that answer)")
    return got[1].p


def zero(bus, cfg, wait_s: float, write: bool) -> tuple[float, dict]:
    c = cfg.can
    prof = mit_profile(c)
    mid, rid = c.motor_id, mit_reply_id(c, prof)
    before = _position(bus, prof, mid, rid, wait_s)
    report: dict = {"before_rad": round(before, 5)}
    if write:
        bus.send(to_message(mit.special_frame(prof, mid, mit.DISABLE)))
        time.sleep(wait_s)
        bus.send(to_message(mit.special_frame(prof, mid, mit.ZERO_POSITION)))
        time.sleep(wait_s)
        after = _position(bus, prof, mid, rid, wait_s)
        report["after_rad"] = round(after, 5)
        step = mit.lsb(-prof.limits.p_max, prof.limits.p_max, mit.P_BITS)
        report["ok"] = abs(after) <= 2 * step
        report["wrote"] = "zero-position frame (FE) to the drive"
    return before, report


def has_registers(c) -> bool:
    """Whether the drive can be read: Damiao's 0x7FF service, unless the config says it cannot."""
    return mit_profile(c).vendor == "damiao" and c.registers_readable


def check_registers(cfg) -> tuple[dict, list[str], str]:
    """The drive's registers against the config (`registers.check_config`); a drive that cannot
    be read gives no values and a warning that its ranges are unchecked."""
    c = cfg.can
    if has_registers(c):
        return regs.check_config(cfg)
    why = ("can.registers_readable = false" if not c.registers_readable else
           f"{mit_profile(c).vendor} firmware has no register service")
    return {}, [], (f"motor 0x{c.motor_id:02X} ({c.profile}): its registers are not read ({why}): "
                    f"its ranges are unchecked; they must be the drive's (can.p_max_rad, "
                    f"can.v_max_rad_s, can.t_max_nm, or the profile's)")


def _table(bus, c, wait_s: float) -> dict[str, dict]:
    want = regs.wanted(c)
    out = {}
    for name, reply in regs.read_all(bus, c.motor_id, wait_s).items():
        have = reply.value if reply is not None else None
        w = want.get(name)
        out[name] = {"rid": regs.DM_REGISTERS[name][0], "drive": have, "teleop": w,
                     "ok": have is not None and (w is None or regs.same(name, have, w))}
    return out


def regs_command(args: argparse.Namespace, cfg) -> int:
    """`teleop can regs`: reads MST_ID, ESC_ID, TIMEOUT, CTRL_MODE, PMAX, VMAX and TMAX over
    0x7FF and compares them with the config. With `--write` the drive is disabled first and each
    register that differs is written (to RAM: a power cycle restores the flash values) with one
    line saying so, and all are read back."""
    c = cfg.can
    if not has_registers(c):
        raise ConfigError(f"teleop can regs: registers over 0x7FF are Damiao's; can.profile "
                          f"{c.profile!r} (can.registers_readable = "
                          f"{str(c.registers_readable).lower()}) has none")
    bus = open_bus(c)
    try:
        with bus_faults(c, "the register exchange over 0x7FF"):
            table, wrote = _exchange(bus, c, args)
    finally:
        bus.shutdown()
    return _print(args, c, table, wrote)


def _exchange(bus, c, args: argparse.Namespace) -> tuple[dict[str, dict], list[dict]]:
    """The registers read (and with --write, written and read back): (table, writes)."""
    wrote: list[dict] = []
    table = _table(bus, c, args.wait_s)
    if all(r["drive"] is None for r in table.values()):
        return {}, wrote
    if not args.write:
        return table, wrote
    prof = mit_profile(c)
    for _ in range(c.disable_repeats):
        bus.send(to_message(mit.special_frame(prof, c.motor_id, mit.DISABLE)))
    for name in regs.WRITABLE:
        row = table[name]
        if row["ok"] or row["teleop"] is None:
            continue
        echo = regs.write(bus, c.motor_id, name, row["teleop"], args.wait_s)
        line = (f"writing {name} (RID {row['rid']}): {_v(name, row['drive'])} -> "
                f"{_v(name, row['teleop'])} (RAM)"
                + ("" if echo is not None else ": no echo from the drive"))
        wrote.append({"register": name, "from": row["drive"], "to": row["teleop"],
                      "echoed": echo is not None})
        if not args.json:
            print(line, flush=True)
    table = _table(bus, c, args.wait_s) if wrote else table
    if args.save:
        args.saved = _save(bus, c, args, bool(wrote))
    return table, wrote


def _save(bus, c, args: argparse.Namespace, changed: bool) -> bool:
    """Store the registers to flash: only a change is worth a flash write, and only a drive
    that reads disabled saves (Damiao's rule, said here rather than ignored)."""
    if not changed:
        _say(args, "nothing changed: flash not written (each write wears it)")
        return False
    prof = mit_profile(c)
    got = mit_request(bus, prof, c.motor_id, mit_reply_id(c, prof), mit.dm_refresh(c.motor_id),
                      args.wait_s)
    if got is None or got[1].status != mit.DM_DISABLED:
        raise ActuatorError(f"motor 0x{c.motor_id:02X}: not saved to flash: the drive does not "
                            f"read disabled ({'no answer' if got is None else hex(got[1].status)})"
                            f"; the values written stay in RAM until a power cycle")
    bus.send(to_message(mit.dm_save(c.motor_id)))
    time.sleep(args.wait_s)                             # the drive sends no reply to a save
    _say(args, f"saved to flash (0xAA): motor 0x{c.motor_id:02X}'s registers survive a power "
               f"cycle")
    return True


def _say(args: argparse.Namespace, line: str) -> None:
    if not args.json:
        print(line, flush=True)


def _print(args: argparse.Namespace, c, table: dict[str, dict], wrote: list[dict]) -> int:
    ok = bool(table) and all(r["ok"] for r in table.values())
    if args.json:
        print(json.dumps({"motor_id": c.motor_id, "bus": f"{c.interface}:{c.channel}",
                          "registers": table, "wrote": wrote,
                          "saved": getattr(args, "saved", False), "ok": ok}))
    elif not table:
        print(f"registers of motor 0x{c.motor_id:02X}: no answer on 0x7FF (check power, wiring, "
              f"termination, the bitrate and the ids: `teleop can scan` lists those that answer)")
    else:
        print(f"registers of motor 0x{c.motor_id:02X} on {c.interface}:{c.channel}: "
              f"{'all as teleop needs' if ok else 'MISMATCH'}"
              + ("" if args.write or ok else " (teleop can regs --write writes teleop's values)"))
        for name, r in table.items():
            unit = regs.DM_REGISTERS[name][1]
            print(f"  {name:9s} RID {r['rid']:2d}  drive {_v(name, r['drive']):>8s}  teleop "
                  f"{_v(name, r['teleop']):>8s} {unit:6s} {'ok' if r['ok'] else 'DIFFERS'}")
    return 0 if ok else 1


def _v(name: str, v) -> str:
    return "-" if v is None else regs.fmt(name, v)
