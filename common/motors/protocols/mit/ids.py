"""`teleop can set-id` on an MIT bus: give one Damiao drive its ESC_ID (the id it takes commands
on, RID 8) and MST_ID (the id it replies on, RID 7) and store them to flash (0xAA).

Damiao drives leave the factory with ESC_ID 0x01 / MST_ID 0x11, so an arm's drives all answer
on one id until each is given its own: one drive powered at a time. The command scans first
(a state refresh on 0x7FF to each id, every reply counted: two drives on one id both answer)
and refuses, before any write, when two drives answer on the drive's id or one already answers
on the id it would get. Then it disables the drive, writes MST_ID and ESC_ID (RAM), reads them
back, saves, and scans again. Whether the firmware takes a new ESC_ID at once or at its next
power-up is the firmware's (the simulated drive: at power-up, from flash); the scan after shows
which, and a power cycle settles it.
"""

from __future__ import annotations

import argparse
import json
import time

from common.errors import ConfigError
from common.motors.driver import bus_faults, open_bus, send_request, to_message
from common.motors.protocols.mit import codec as mit, registers as regs
from common.motors.protocols.mit.keys import mit_profile, mit_reply_id
from common.motors.protocols.mit.tools import has_registers

FACTORY_ESC_ID = 0x01


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--from-id", type=lambda s: int(s, 0), default=FACTORY_ESC_ID,
                   help="MIT: the ESC_ID the drive answers on now (default 0x01, Damiao's "
                        "factory id)")
    p.add_argument("--to-id", type=lambda s: int(s, 0),
                   help="MIT: the ESC_ID to give it (default: the config's can.motor_id, of "
                        "--joint's joint on an arm)")
    p.add_argument("--to-reply-id", type=lambda s: int(s, 0),
                   help="MIT: the MST_ID to give it (default: the config's can.reply_id, or "
                        "the profile's for --to-id: Damiao id + 0x10)")


def targets(args: argparse.Namespace, c) -> tuple[int, int]:
    """(ESC_ID, MST_ID) the drive is to get."""
    prof = mit_profile(c)
    if args.to_id is None:
        esc, mst = c.motor_id, mit_reply_id(c, prof)
    else:
        esc, mst = args.to_id, prof.reply_id(args.to_id)
    if args.to_reply_id is not None:
        mst = args.to_reply_id
    for name, v in (("ESC_ID", esc), ("MST_ID", mst), ("--from-id", args.from_id)):
        if not 1 <= v <= 0x7FE:
            raise ConfigError(f"{name} 0x{v:X}: must be in 0x001..0x7FE (0x7FF is the register "
                              f"service's id)")
    if mst == prof.cmd_id(esc):
        raise ConfigError(f"MST_ID 0x{mst:X} equals the command id of ESC_ID 0x{esc:X}: "
                          f"replies and commands need different ids")
    return esc, mst


def scan_ids(bus, prof: mit.MitProfile, ids: list[int], wait_s: float) -> list[dict]:
    """Each id gets a state refresh on 0x7FF; every state reply within `wait_s` is one drive
    (one entry each, so two drives on one id give two). Error frames in an id's window are
    counted too: two drives sending one id's reply at once collide on a real bus."""
    found = []
    for mid in ids:
        send_request(bus, mit.dm_refresh(mid))
        end = time.perf_counter() + wait_s
        errors = 0
        while (left := end - time.perf_counter()) > 0:
            m = bus.recv(timeout=left)
            if m is None:
                continue
            if m.is_error_frame:
                errors += 1
                continue
            data = bytes(m.data)
            if m.is_extended_id or m.is_remote_frame or len(data) != 8 or \
                    m.arbitration_id in (mit.DM_SERVICE_ID, prof.cmd_id(mid)):
                continue                # our own request echoed, or not a state reply
            if (data[0] & 0x0F) != (mid & 0x0F) or mit.dm_parse_service(data) is not None:
                continue
            fb = mit.unpack_reply(prof, data)
            found.append({"motor_id": mid, "reply_id": m.arbitration_id, "status": fb.status,
                          "position_rad": round(fb.p, 4)})
        if errors:
            found.append({"motor_id": mid, "reply_id": None, "error_frames": errors})
    return found


def _count(found: list[dict], mid: int) -> int:
    return sum(1 for f in found if f["motor_id"] == mid)


def _show(title: str, found: list[dict]) -> None:
    print(f"{title}: {sum(1 for f in found if f['reply_id'] is not None)} answered")
    for f in found:
        if f["reply_id"] is None:
            print(f"  id 0x{f['motor_id']:02X}: {f['error_frames']} error frame(s) while it "
                  f"was asked (two drives answering at once collide)")
        else:
            print(f"  id 0x{f['motor_id']:02X}  replies on 0x{f['reply_id']:X}  status "
                  f"{f['status']}  position {f['position_rad']} rad")


def _refuse(from_id: int, esc: int, before: list[dict]) -> str:
    """Why nothing may be written, or ''."""
    n = _count(before, from_id)
    if n > 1:
        return (f"{n} answers at id 0x{from_id:02X} (two or more drives share it): power one "
                f"drive at a time and run this again for each; nothing written")
    if n == 0:
        return ""
    if esc != from_id and _count(before, esc):
        return (f"a drive already answers at id 0x{esc:02X}: give this one another id "
                f"(--to-id), or power only this drive; nothing written")
    return ""


def _read(bus, ids: tuple[int, ...], name: str, wait_s: float) -> float | int | None:
    """The register's value from the first of `ids` that answers, or None."""
    for mid in ids:
        got = regs.read(bus, mid, name, wait_s)
        if got is not None:
            return got.value
    return None


class _Failed(Exception):
    """A step of the change failed: its one line, exit 1."""


def set_ids(args: argparse.Namespace, cfg) -> int:
    c = cfg.can
    if not has_registers(c):
        raise ConfigError(f"teleop can set-id: can.profile {c.profile!r} has no register "
                          f"service (Damiao's over 0x7FF sets ESC_ID and MST_ID); set its id "
                          f"with the vendor's tool")
    if args.wait_s <= 0:
        raise ConfigError(f"--wait-s {args.wait_s}: must be > 0")
    if not 1 <= args.first_id <= args.last_id <= 0x7FE:
        raise ConfigError(f"--first-id {args.first_id} / --last-id {args.last_id}: need "
                          f"1 ≤ first ≤ last ≤ 2046")
    prof = mit_profile(c)
    esc, mst = targets(args, c)
    src = args.from_id
    ids = sorted(set(range(args.first_id, args.last_id + 1)) | {src, esc})
    report: dict = {"bus": f"{c.interface}:{c.channel}", "from_id": src, "esc_id": esc,
                    "mst_id": mst, "wrote": [], "saved": False}
    bus = open_bus(c)
    try:
        with bus_faults(c, "setting the drive's ids over 0x7FF"):
            report["before"] = before = scan_ids(bus, prof, ids, args.wait_s)
            if not args.json:
                _show(f"scan before, ids 0x{ids[0]:02X}..0x{ids[-1]:02X}", before)
            if (why := _refuse(src, esc, before)):
                raise ConfigError(why)
            try:
                if not _count(before, src):
                    raise _Failed(f"no drive answers at id 0x{src:02X} (check power, wiring, "
                                  f"termination and the bitrate; --from-id names the id it "
                                  f"answers on now, the scan lists those that do)")
                report["wrote"] = _write(bus, c, prof, src, esc, mst, args)
                report["saved"] = _save(bus, prof, src, esc, bool(report["wrote"]), args)
            except _Failed as err:
                report["problem"] = str(err)
            report["after"] = after = scan_ids(bus, prof, ids, args.wait_s)
    finally:
        bus.shutdown()
    now_at = any(f["motor_id"] == esc and f["reply_id"] == mst for f in after)
    report["answers_at_new_ids"] = now_at
    report["ok"] = ok = "problem" not in report
    if args.json:
        print(json.dumps(report))
        return 0 if ok else 1
    _show("scan after", after)
    if not ok:
        print(f"set-id FAILED: {report['problem']}")
    elif not report["wrote"]:
        print(f"the drive already has ESC_ID 0x{esc:02X} and MST_ID 0x{mst:X}: nothing written, "
              f"flash not written")
    elif now_at:
        print(f"the drive answers at ESC_ID 0x{esc:02X} and replies on MST_ID 0x{mst:X}; both "
              f"stored to flash")
    else:
        print(f"stored to flash: ESC_ID 0x{esc:02X}, MST_ID 0x{mst:X}; this firmware takes the "
              f"new ESC_ID at its next power-up: power-cycle the drive, then `teleop can scan` "
              f"shows it at 0x{esc:02X}")
    return 0 if ok else 1


def _write(bus, c, prof, src: int, esc: int, mst: int, args) -> list[dict]:
    """Disable the drive, write the registers that differ (MST_ID first: the drive answers the
    ESC_ID write on its new MST_ID, which a read finds on any id), read both back."""
    for _ in range(c.disable_repeats):
        bus.send(to_message(mit.special_frame(prof, src, mit.DISABLE)))
    have = {name: _read(bus, (src,), name, args.wait_s) for name in ("MST_ID", "ESC_ID")}
    want = {"MST_ID": mst, "ESC_ID": esc}
    wrote = []
    for name in ("MST_ID", "ESC_ID"):
        if have[name] is not None and int(have[name]) == want[name]:
            continue
        echo = regs.write(bus, src, name, want[name], args.wait_s)
        wrote.append({"register": name, "from": have[name], "to": want[name],
                      "echoed": echo is not None})
        if not args.json:
            print(f"writing {name} (RID {regs.DM_REGISTERS[name][0]}): "
                  f"{regs.fmt(name, have[name]) if have[name] is not None else '-'} -> "
                  f"{regs.fmt(name, want[name])} (RAM)"
                  + ("" if echo is not None else ": no echo from the drive"), flush=True)
    if not wrote:
        return wrote
    for name in ("MST_ID", "ESC_ID"):
        value = _read(bus, (src, esc), name, args.wait_s)
        if value is None or int(value) != want[name]:
            raise _Failed(f"drive at id 0x{src:02X}: {name} reads "
                          f"{'nothing' if value is None else regs.fmt(name, value)} after "
                          f"writing {regs.fmt(name, want[name])}; nothing saved to flash "
                          f"(a power cycle restores the old ids)")
    return wrote


def _save(bus, prof, src: int, esc: int, changed: bool, args) -> bool:
    """0xAA to the id the drive answers on now (the old one, or the new one on a firmware that
    took it at once), only when something changed and the drive reads disabled."""
    if not changed:
        return False
    for mid in (src, esc):
        got = _refresh(bus, prof, mid, args.wait_s)
        if got is None:
            continue
        if got != mit.DM_DISABLED:
            raise _Failed(f"drive at id 0x{mid:02X}: not saved to flash: it does not read "
                          f"disabled (status 0x{got:X}); the new ids stay in RAM until a "
                          f"power cycle")
        bus.send(to_message(mit.dm_save(mid)))
        time.sleep(args.wait_s)                     # the drive sends no reply to a save
        if not args.json:
            print(f"saved to flash (0xAA) at id 0x{mid:02X}", flush=True)
        return True
    raise _Failed(f"the drive answers neither at 0x{src:02X} nor at 0x{esc:02X} after the "
                  f"write; nothing saved (a power cycle restores the old ids)")


def _refresh(bus, prof, mid: int, wait_s: float) -> int | None:
    """The status of the one drive at `mid`, or None."""
    got = scan_ids(bus, prof, [mid], wait_s)
    replies = [f for f in got if f["reply_id"] is not None]
    return replies[0]["status"] if replies else None
