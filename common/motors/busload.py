"""How much of a CAN bus a side's motors take per tick, and the check that refuses too much.

Pure: frame sizes, bitrates and the loop rate in, bus time and load out. The bit-count model
(docs/can-arms.md has the derivation and the table of what fits):

- Classic CAN 2.0 data frame, n data bytes: SOF 1 + identifier 11 (29-bit: 11 + SRR + IDE + 18)
  + RTR 1 + IDE 1 + r0 1 + DLC 4 + 8n + CRC 15 + CRC delimiter 1 + ACK 2 + EOF 7, then the
  intermission of 3 before the next frame: 47 + 8n bits (11-bit id), 67 + 8n (29-bit).
  Stuffing can insert one bit after every 4 following the first of the 34 + 8n (54 + 8n)
  bits from SOF to the end of the CRC.
- CAN FD frame with bit-rate switch: at the nominal rate SOF, identifier, RRS, IDE, FDF, res,
  BRS (17 bits, 11-bit id) and, after the data phase, CRC delimiter, ACK 2, EOF 7, intermission
  3 (13 bits); at the data rate ESI, DLC 4, the data, the stuff count 4, CRC 17 (≤ 16 bytes) or
  21, and the fixed stuff bits of the CRC field (one per 4 bits of stuff count + CRC: 6 or 7).
  Payloads are padded to the next FD length (12, 16, 20, 24, 32, 48, 64). Without BRS every bit
  runs at the nominal rate. Dynamic stuffing can add one bit per 4 from SOF to the data's end.
- `stuffing = "none"` counts no stuff bits (the frame's nominal length: what bus-load figures
  usually quote, and what the 80 % limit leaves room for); `"worst"` adds the ISO 11898 bound
  for every frame (a guarantee no payload can exceed).

What one joint puts on its bus per tick is its protocol's (`Protocol.joint_frames`): an MIT
joint one 8-byte command and one reply (8 bytes, 6 for Katz); an ODrive axis in torque control
one 8-byte Set_Input_Torque plus its cyclic 8-byte Encoder_Estimates (and an RTR request per
tick when polled). Heartbeats and other rare frames are left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from common.errors import ConfigError

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
STUFFING = ("none", "worst")
DEFAULT_LIMIT = 0.8
SUGGESTED_FD = (1_000_000, 5_000_000)


@dataclass(frozen=True)
class FrameSpec:
    """One frame a joint puts on the bus every tick."""
    data_bytes: int
    extended_id: bool = False
    remote: bool = False          # an RTR request: no data field whatever its DLC


@dataclass(frozen=True)
class BusTiming:
    """How a bus runs: nominal rate, and the FD data rate when `fd`."""
    bitrate: int = 1_000_000
    fd: bool = False
    data_bitrate: int = 5_000_000
    brs: bool = True              # FD: the data phase at data_bitrate

    def describe(self) -> str:
        if self.fd:
            return f"CAN FD {_mbit(self.bitrate)}/{_mbit(self.data_bitrate)} Mbit/s"
        return f"{_mbit(self.bitrate)} Mbit/s classic CAN"


def _mbit(bps: int) -> str:
    return f"{bps / 1e6:g}"


def fd_length(n: int) -> int:
    """The FD payload a frame of `n` bytes is padded to."""
    for length in FD_LENGTHS:
        if length >= n:
            return length
    raise ValueError(f"{n} bytes do not fit one CAN FD frame (64 at most)")


def frame_bits(f: FrameSpec, fd: bool, stuffing: str = "none") -> tuple[int, int]:
    """(bits at the nominal rate, bits at the data rate) of one frame and its intermission."""
    if stuffing not in STUFFING:
        raise ValueError(f"stuffing {stuffing!r} is not one of {', '.join(STUFFING)}")
    n = 0 if f.remote else f.data_bytes
    if not fd:
        if n > 8:
            raise ValueError(f"{n} data bytes do not fit a classic CAN frame")
        head = 54 if f.extended_id else 34            # SOF .. end of DLC, plus CRC 15
        stuffed = head + 8 * n
        bits = stuffed + 13                           # CRC delim, ACK 2, EOF 7, IFS 3
        if stuffing == "worst":
            bits += (stuffed - 1) // 4
        return bits, 0
    n = fd_length(n)
    arb = 37 if f.extended_id else 17                 # SOF .. BRS
    crc = 17 if n <= 16 else 21
    data = 1 + 4 + 8 * n + 4 + crc + math.ceil((4 + crc) / 4)   # ESI .. CRC, fixed stuff bits
    nominal = arb + 13                                # + CRC delim, ACK 2, EOF 7, IFS 3
    if stuffing == "worst":
        arb_stuff = (arb - 1) // 4                    # the bound over SOF .. end of data,
        data_stuff = (arb + 5 + 8 * n - 1) // 4 - arb_stuff   # split where the rate switches
        nominal += arb_stuff
        data += data_stuff
    return nominal, data


def frame_time_s(f: FrameSpec, timing: BusTiming, stuffing: str = "none") -> float:
    """Seconds one frame holds the bus."""
    nominal, data = frame_bits(f, timing.fd, stuffing)
    if not timing.fd:
        return nominal / timing.bitrate
    fast = timing.data_bitrate if timing.brs else timing.bitrate
    return nominal / timing.bitrate + data / fast


def load(per_joint: Sequence[Sequence[FrameSpec]], timing: BusTiming, rate_hz: float,
         stuffing: str = "none") -> float:
    """The bus's load as a fraction (1.0 = 100 %): every joint's frames, `rate_hz` times a second."""
    busy = sum(frame_time_s(f, timing, stuffing) for frames in per_joint for f in frames)
    return busy * rate_hz


@dataclass(frozen=True)
class BusPlan:
    """What one bus must carry: its name, timing, the joints' frames, and whether FD is possible."""
    name: str
    timing: BusTiming
    per_joint: tuple[tuple[FrameSpec, ...], ...]
    fd_capable: bool = False      # every drive on it speaks CAN FD
    protocol: str = "CAN"         # for the message: the protocol's title


def how_many_fit(frames: Sequence[FrameSpec], timing: BusTiming, rate_hz: float,
                 limit: float, stuffing: str = "none") -> int:
    """The most joints of one kind a bus carries within `limit`."""
    one = load([frames], timing, rate_hz, stuffing)
    return int(limit / one + 1e-9) if one > 0 else 0


def check(plan: BusPlan, rate_hz: float, limit: float = DEFAULT_LIMIT,
          stuffing: str = "none") -> float:
    """The bus's load; above `limit` a ConfigError of one line naming the bus, the load and what
    would fit (fewer joints, a lower rate, or CAN FD where the drives speak it)."""
    got = load(plan.per_joint, plan.timing, rate_hz, stuffing)
    if got <= limit:
        return got
    n = len(plan.per_joint)
    worst = max(plan.per_joint, key=lambda fr: load([fr], plan.timing, rate_hz, stuffing))
    fit = how_many_fit(worst, plan.timing, rate_hz, limit, stuffing)
    hz = math.floor(limit / got * rate_hz)
    where = f"{fit} fit" if fit < n else "they fit"
    alt = [f"{where} at {rate_hz:g} Hz, all {n} at {hz} Hz or less"]
    if plan.fd_capable and not plan.timing.fd:
        fd = BusTiming(SUGGESTED_FD[0], True, SUGGESTED_FD[1])
        fd_load = load(plan.per_joint, fd, rate_hz, stuffing)
        if fd_load <= limit:
            alt.append(f"or use {fd.describe()} ({fd_load:.0%})")
    alt.append("or split them over more buses")
    raise ConfigError(f"can bus {plan.name}: {n} {plan.protocol} joints at {rate_hz:g} Hz need "
                      f"{got:.0%} of {plan.timing.describe()} (limit {limit:.0%}); "
                      + ", ".join(alt))


# -- the table of docs/can-arms.md -----------------------------------------------------------

TABLE_TIMINGS = (BusTiming(500_000), BusTiming(1_000_000), BusTiming(1_000_000, True, 2_000_000),
                 BusTiming(1_000_000, True, 5_000_000), BusTiming(1_000_000, True, 8_000_000))


def table(rates_hz: Sequence[float] = (1000.0, 500.0), limit: float = DEFAULT_LIMIT,
          stuffing: str = "none") -> str:
    """A markdown table: per bus timing, one joint's load and how many joints fit."""
    head = "| joint | bus | " + " | ".join(f"load/joint @ {r:g} Hz | fit @ {r:g} Hz"
                                           for r in rates_hz) + " |"
    rows = [head, "|" + "---|" * (2 + 2 * len(rates_hz))]
    from common.motors import protocols
    for name, frames, fd in (row for spec in protocols.every() for row in spec.load_table()):
        for t in TABLE_TIMINGS:
            if t.fd and not fd:
                continue                              # e.g. CANSimple is classic CAN
            cells = []
            for r in rates_hz:
                cells += [f"{load([frames], t, r, stuffing):.1%}",
                          str(how_many_fit(frames, t, r, limit, stuffing))]
            rows.append(f"| {name} | {t.describe()} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    from common.config import CanConfig
    from common.motors import protocols
    p = argparse.ArgumentParser(prog="python -m common.motors.busload",
                                description="CAN bus load of N joints (docs/can-arms.md)")
    p.add_argument("--table", action="store_true", help="print the table of what fits")
    p.add_argument("--joints", type=int, default=8)
    p.add_argument("--protocol", choices=protocols.names(), default=protocols.DEFAULT,
                   help="; ".join(f"{s.name}: {s.summary}" for s in protocols.every()))
    p.add_argument("--rate-hz", type=float, default=1000.0)
    p.add_argument("--bitrate", type=int, default=1_000_000)
    p.add_argument("--fd", action="store_true")
    p.add_argument("--data-bitrate", type=int, default=5_000_000)
    p.add_argument("--limit", type=float, default=DEFAULT_LIMIT)
    p.add_argument("--stuffing", choices=STUFFING, default="none")
    a = p.parse_args(argv)
    if a.table:
        print(table(limit=a.limit, stuffing=a.stuffing))
        return 0
    spec, c = protocols.get(a.protocol), CanConfig()       # a joint at the default keys
    plan = BusPlan("can0", BusTiming(a.bitrate, a.fd, a.data_bitrate),
                   (spec.joint_frames(c),) * a.joints, fd_capable=spec.fd_capable(c),
                   protocol=spec.title)
    try:
        got = check(plan, a.rate_hz, a.limit, a.stuffing)
    except ConfigError as err:
        print(err)
        return 2
    print(f"can bus can0: {a.joints} {plan.protocol} joints at {a.rate_hz:g} Hz need {got:.0%} "
          f"of {plan.timing.describe()} (limit {a.limit:.0%})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
