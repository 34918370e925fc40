"""`teleop can regs`: a Damiao drive's registers beside what teleop's config needs.

Reads MST_ID, ESC_ID, TIMEOUT, CTRL_MODE, PMAX, VMAX and TMAX over 0x7FF and compares them with
the config (`common.motors.registers`). Nothing is written unless `--write` is given; then the
drive is disabled first and each register that differs is written (to RAM: a power cycle restores
the flash values) with one line saying so, and all are read back.
"""

from __future__ import annotations

import argparse
import json

from common.errors import ConfigError
from common.motors import mit, registers as regs
from common.motors.cli_common import add_bus_arguments, config_from, protocol_of
from common.motors.driver import mit_profile, open_bus, to_message


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--write", action="store_true",
                   help="write teleop's value to each register that differs (RAM; the drive "
                        "is disabled first)")
    p.add_argument("--wait-s", type=float, default=0.05, help="wait for each register reply")
    p.add_argument("--json", action="store_true")


def _table(bus, c, wait_s: float) -> dict[str, dict]:
    want = regs.wanted(c)
    out = {}
    for name, reply in regs.read_all(bus, c.motor_id, wait_s).items():
        have = reply.value if reply is not None else None
        w = want.get(name)
        out[name] = {"rid": regs.DM_REGISTERS[name][0], "drive": have, "teleop": w,
                     "ok": have is not None and (w is None or regs.same(name, have, w))}
    return out


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    c = cfg.can
    if protocol_of(args, cfg) != "mit" or mit_profile(c).vendor != "damiao":
        raise ConfigError(f"teleop can regs: registers over 0x7FF are Damiao's; can.profile "
                          f"{c.profile!r} with protocol {protocol_of(args, cfg)!r} has none")
    if args.wait_s <= 0:
        raise ConfigError(f"--wait-s {args.wait_s}: must be > 0")
    wrote: list[dict] = []
    bus = open_bus(c)
    try:
        table = _table(bus, c, args.wait_s)
        if all(r["drive"] is None for r in table.values()):
            table = {}
        elif args.write:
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
            if wrote:
                table = _table(bus, c, args.wait_s)
    finally:
        bus.shutdown()
    ok = bool(table) and all(r["ok"] for r in table.values())
    if args.json:
        print(json.dumps({"motor_id": c.motor_id, "bus": f"{c.interface}:{c.channel}",
                          "registers": table, "wrote": wrote, "ok": ok}))
    elif not table:
        print(f"registers of motor 0x{c.motor_id:02X}: no answer on 0x7FF (check power, ids, "
              f"bitrate)")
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
