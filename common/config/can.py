"""`[can]`: one motor over CAN, its bus, unit conversion, limits and safety (`common.motors`);
`[can.sim]`: its simulated drive (`sim.drives`); and, in the same `[can]` table, each protocol's
own keys (`Protocol.keys`: `common.motors.protocols.NAME.keys`).

Controller units are deg, deg/s and force units; the drive speaks rad, rad/s and N·m:
position_deg = direction · rad · position_deg_per_rad − zero_offset_deg,
torque_nm = direction · u · torque_nm_per_unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from common.config.fields import fld
from common.errors import ConfigError
from common.motors import protocols

# what a simulated drive can be told to do wrong (`sim.drives.host.SimCanMotor.inject`)
FAULTS = ("none", "no_reply", "error", "over_temperature", "bus_error")


@dataclass(frozen=True)
class CanSimConfig:
    """The simulated drive that stands for the motor (`sim.drives`): its timing, faults and the
    plant it drives."""
    rt_priority: int = fld(0, "SCHED_FIFO priority of its bus thread "
                           "(it stands for hardware; 0 = normal scheduling)", lo=0, hi=99)
    reply_latency_s: float = fld(0.0002, "delay before each reply",
                                 lo=0.0)
    timeout_s: float = fld(0.05, "no command for this long disables it "
                           "(Damiao status 0xD, ODrive watchdog); 0: keep the last "
                           "command (CubeMars-like)", lo=0.0)
    temperature_c: float = fld(35.0, "reported temperature", lo=0.0)
    fault: str = fld("none", "injected fault", choices=FAULTS)
    fault_after_s: float = fld(0.0, "inject the fault this long after "
                               "enable", lo=0.0)
    fault_temperature_c: float = fld(100.0, "temperature during an "
                                     "over_temperature fault", lo=0.0)
    reply_dlc: int = fld(0, "MIT: reply length 6 or 8 (0: the "
                         "profile's)", lo=0, hi=8)
    inertia_kg_m2: float = fld(0.0, "true inertia at the drive shaft "
                               "(kg·m²); > 0 makes the drive's plant this SI one (with "
                               "damping_nm_s_rad, coulomb_nm) instead of plant.* "
                               "in the paper's units", lo=0.0)
    damping_nm_s_rad: float = fld(0.0, "true viscous friction (N·m·s/rad; "
                                  "with inertia_kg_m2 > 0)", lo=0.0)
    coulomb_nm: float = fld(0.0, "true Coulomb friction (N·m; with "
                            "inertia_kg_m2 > 0)", lo=0.0)
    wall: bool = fld(False, "the env wall acts on the plant")
    operator: bool = fld(False, "the operator model (operator.*) pushes "
                         "the plant; its profile clock starts at the drive's first enable")
    heartbeat_period_s: float = fld(0.1, "ODrive: heartbeat period",
                                    lo=0.0, lo_open=True)
    registers: str = fld("factory", "MIT: what the drive's ranges (PMAX/VMAX/TMAX) and MST_ID are "
                         "at start: factory (the profile's, as a new or power-cycled drive) or "
                         "config (teleop's, as after `teleop can regs --write`)",
                         choices=("factory", "config"))
    torque_limit_nm: float = fld(0.0, "ODrive: the axis's own torque clamp (N·m; 0: none)",
                                 lo=0.0)
    encoder_period_s: float = fld(0.001, "ODrive: Encoder_Estimates period "
                                  "(0: only on request)", lo=0.0)


@dataclass(frozen=True)
class CanKeys:
    """What every motor over CAN has, whatever its protocol."""
    interface: str = fld("virtual", "python-can interface name (virtual, udp_multicast, "
                         "socketcan, pcan, …)")
    channel: str = fld("teleop-can", "python-can channel (virtual: any name; udp_multicast: a "
                       "multicast group such as 239.74.163.2; socketcan: can0)")
    bitrate: int = fld(0, "bus (CAN FD: nominal) bitrate in bit/s passed to the interface (0: "
                       "do not pass; an arm's bus-load check then assumes 1 Mbit/s)", lo=0)
    bus_options: list[str] = fld([], "extra python-can Bus arguments as KEY=VALUE "
                                 "(e.g. port=43113 for udp_multicast)")
    fd: bool = fld(False, "CAN FD frames with bit-rate switch (Damiao drives speak it; the "
                   "interface gets fd=True, and data_bitrate when bitrate is set)")
    data_bitrate: int = fld(5_000_000, "CAN FD data-phase bitrate in bit/s (with can.fd)",
                            lo=1)
    max_bus_load: float = fld(0.8, "an arm refuses to start when a bus's computed load exceeds "
                              "this fraction (common.motors.busload)", lo=0.0, lo_open=True,
                              hi=1.0)
    bus_load_stuffing: str = fld("none", "stuff bits in the bus-load model: 'none' (nominal "
                                 "frame length) or 'worst' (the ISO 11898 bound per frame)",
                                 choices=("none", "worst"))
    collect_timeout_s: float = fld(0.0, "arm: read() waits up to this for every joint's reply "
                                   "to the last command (0: take what has arrived)", lo=0.0)
    torque_nm_per_unit: float = fld(0.1, "N·m at the drive per controller force unit",
                                    lo=0.0, lo_open=True)
    position_deg_per_rad: float = fld(180.0 / math.pi, "controller degrees per drive radian "
                                      "(include any gearing here)", lo=0.0, lo_open=True)
    direction: int = fld(1, "+1, or −1 if the drive's positive sense is the controller's "
                         "negative", lo=-1, hi=1)
    zero_offset_deg: float = fld(0.0, "controller position = direction·drive − this (deg)")
    max_torque_nm: float = fld(2.0, "commands are clamped to ±this at the drive",
                               lo=0.0, lo_open=True)
    max_velocity_rad_s: float = fld(20.0, "measured |velocity| above this is a safe stop",
                                    lo=0.0, lo_open=True)
    position_min_deg: float = fld(-720.0, "soft limit: controller position below this is a "
                                  "safe stop")
    position_max_deg: float = fld(720.0, "soft limit: controller position above this is a "
                                  "safe stop")
    max_temperature_c: float = fld(80.0, "reported drive temperature above this is a safe "
                                   "stop", lo=0.0)
    watchdog_timeout_s: float = fld(0.05, "host watchdog: no command() for this long while "
                                    "enabled is a safe stop", lo=0.0, lo_open=True)
    reply_timeout_s: float = fld(0.005, "a reply (ODrive: an encoder estimate) later than this "
                                 "counts as missed", lo=0.0, lo_open=True)
    max_missed_replies: int = fld(20, "consecutive missed replies beyond this are a safe stop",
                                  lo=0)
    disable_repeats: int = fld(3, "send the disable frames this many times on every exit path "
                               "(idempotent; covers a bus that can drop a frame)", lo=1, hi=20)
    max_bus_errors: int = fld(10, "bus errors (error frames, failed sends/receives) beyond "
                              "this are a safe stop", lo=0)
    enable_timeout_s: float = fld(0.5, "enable() fails if the drive has not answered by then",
                                  lo=0.0, lo_open=True)
    send_timeout_s: float = fld(0.0005, "wait at most this for TX-queue space per frame",
                                lo=0.0)
    io_poll_s: float = fld(0.001, "the bus thread wakes at least this often to check timers",
                           lo=0.0, lo_open=True)
    io_rt_priority: int = fld(0, "SCHED_FIFO priority of the driver's CAN bus thread "
                              "(io_mode 'thread' only); 0 = normal scheduling", lo=0, hi=99)
    io_mode: str = fld("thread", "who receives from the bus: 'thread' = the driver's bus thread "
                       "(replies are decoded as they arrive, read() copies the newest); 'poll' = "
                       "the caller's thread drains the bus in read() (no GIL hand-off per frame; "
                       "the background thread only runs the host watchdog)",
                       choices=("thread", "poll"))
    udp_drop_own_frames: bool = fld(True, "udp_multicast: the kernel drops this bus's own "
                                    "frames (python-can hands each back to its sender; "
                                    "common/motors/udp_bus.py)")
    io_poll_max_frames: int = fld(64, "poll mode: at most this many frames are drained per read()",
                                  lo=1)
    io_watchdog_period_s: float = fld(0.005, "poll mode: the background thread checks the host "
                                      "watchdog this often", lo=0.0, lo_open=True)


# each protocol's own keys, in the registry's order, after the shared ones
_PROTOCOL_KEYS = tuple(spec.keys() for spec in protocols.every())


@dataclass(frozen=True)
class CanConfig(*reversed(_PROTOCOL_KEYS), CanKeys):  # type: ignore[misc]
    """One motor over CAN: the shared keys (`CanKeys`), each protocol's, and `sim`."""
    sim: CanSimConfig = field(default_factory=CanSimConfig,
                              metadata={"doc": "the simulated drive"})

    # keys that moved to [can.sim]: an old file is one line naming the new key
    MOVED: ClassVar[dict[str, str]] = {
        "sim_rt_priority": "sim.rt_priority",
        "sim_reply_latency_s": "sim.reply_latency_s",
        "sim_timeout_s": "sim.timeout_s",
        "sim_temperature_c": "sim.temperature_c",
        "sim_fault": "sim.fault",
        "sim_fault_after_s": "sim.fault_after_s",
        "sim_fault_temperature_c": "sim.fault_temperature_c",
        "sim_reply_dlc": "sim.reply_dlc",
        "sim_inertia_kg_m2": "sim.inertia_kg_m2",
        "sim_damping_nm_s_rad": "sim.damping_nm_s_rad",
        "sim_coulomb_nm": "sim.coulomb_nm",
        "sim_wall": "sim.wall",
        "sim_operator": "sim.operator",
        "sim_heartbeat_period_s": "sim.heartbeat_period_s",
        "sim_encoder_period_s": "sim.encoder_period_s",
    }


def check_can(c: CanConfig) -> None:
    """The [can] keys across each other (each key's own range is its field's): the shared
    ones, then each protocol's (`Protocol.check_keys`)."""
    if c.direction not in (1, -1):
        raise ConfigError(f"config key 'can.direction': {c.direction} must be 1 or -1")
    if c.position_min_deg >= c.position_max_deg:
        raise ConfigError(f"config key 'can.position_min_deg': {c.position_min_deg} is not "
                          f"below can.position_max_deg = {c.position_max_deg}")
    if c.sim.reply_dlc not in (0, 6, 8):
        raise ConfigError(f"config key 'can.sim.reply_dlc': {c.sim.reply_dlc} is not 0, 6 or 8")
    for item in c.bus_options:
        if "=" not in item or not item.split("=", 1)[0].strip():
            raise ConfigError(f"config key 'can.bus_options': {item!r} is not KEY=VALUE")
    for spec in protocols.every():
        spec.check_keys(c)
