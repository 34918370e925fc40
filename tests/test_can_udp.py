"""Across processes over python-can's udp_multicast: a simulated drive in a subprocess answers
the driver in this process; and a driver in a subprocess is stopped by SIGTERM or by an uncaught
exception, and its disable frame is seen on the bus. udp_multicast echoes one's own frames, so
both sides filter by arbitration id. Each test has its own multicast group and port."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import can
import pytest

from common.motors.protocols.mit import codec as mit
from common.motors.protocols.odrive import codec as od
from common.motors.protocols.mit.driver import MitMotor
from common.motors.protocols.odrive.driver import OdriveMotor

from conftest_can import can_cfg, drain, run_for

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def group():
    return f"239.74.{random.randint(100, 250)}.{random.randint(1, 250)}", random.randint(40000, 59999)


def start(args: list[str], duration_s: float = 15.0) -> subprocess.Popen:
    # --foreground: a signal to `timeout` reaches the child once (without it, once directly and
    # once through the process group, and a second SIGTERM that lands after Python's own
    # finalisation has restored the default action kills the child: exit -15 instead of 143)
    p = subprocess.Popen(["timeout", "--foreground", "-s", "KILL", str(duration_s + 10),
                          sys.executable, *args],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    return p


def wait_line(p: subprocess.Popen, want: str, timeout_s: float = 10.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        line = p.stdout.readline()
        if want in line:
            return
        if not line and p.poll() is not None:
            raise AssertionError(f"process ended: {p.stderr.read()}")
    raise AssertionError(f"no {want!r} within {timeout_s} s")


def sim_process(protocol, grp, port, *extra):
    p = start(["-m", "common.cli.main", "can", "simulate", "--interface", "udp_multicast", "--channel", grp,
               "--bus-option", f"port={port}", "--protocol", protocol, "--duration-s", "15", *extra])
    wait_line(p, "ready")
    return p


def stop(p: subprocess.Popen) -> str:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=15)
    return out + err


def udp_cfg(grp, port, **keys):
    return can_cfg(channel=grp, interface="udp_multicast", bus_options=[f"port={port}"], **keys)


@pytest.mark.parametrize("protocol,profile", [("mit", "dm-j4310"), ("mit", "ak80-6"),
                                              ("odrive", "dm-j4310")])
def test_driver_here_simulated_drive_in_another_process(group, protocol, profile):
    grp, port = group
    sim = sim_process(protocol, grp, port, "--profile", profile, "--timeout-s", "1")
    # how many replies come within a deadline is the host's (bench can, make realtime); here the
    # drive in the other process answers and moves, and a stall of either process trips nothing
    cfg = udp_cfg(grp, port, profile=profile, reply_timeout_s=0.05, max_missed_replies=200,
                  watchdog_timeout_s=2.0)
    spy = can.Bus(interface="udp_multicast", channel=grp, port=port)
    try:
        with (MitMotor if protocol == "mit" else OdriveMotor)(cfg, "master") as m:
            m.enable()
            x0 = m.read().position
            run_for(m, 2.0, 0.25)
            fb = m.read()
            assert fb.position > x0 + 0.5 and fb.velocity > 0 and not fb.fault
            assert m.status()["replies"] > 0
            drain(spy, 0.0)        # keep the spy's UDP buffer from overflowing before close
        msgs = drain(spy, 0.2)
        if protocol == "mit":
            assert any(x.arbitration_id == 0x001 and bytes(x.data) == mit.DISABLE for x in msgs)
        else:
            idle = od.set_axis_state(0, od.AxisState.IDLE)
            assert any(x.arbitration_id == idle.arbitration_id and bytes(x.data) == idle.data
                       for x in msgs)
    finally:
        spy.shutdown()
        out = stop(sim)
    assert "done received=" in out


DRIVER = textwrap.dedent("""
    import sys, time
    from common.config import load_config
    from common.motors.protocols.mit.driver import MitMotor
    from common.runtime.signals import raise_on_sigterm
    grp, port, how = sys.argv[1], sys.argv[2], sys.argv[3]
    cfg = load_config(None, ['can.interface="udp_multicast"', f'can.channel="{grp}"',
                             f'can.bus_options=["port={port}"]', 'can.reply_timeout_s=0.05'])
    raise_on_sigterm()
    m = MitMotor(cfg, "master")          # no `with`: the exit paths must still disable
    m.enable()
    print("enabled", flush=True)
    end = time.monotonic() + 10
    i = 0
    while time.monotonic() < end:
        m.command(0.5)
        time.sleep(0.001)
        i += 1
        if how == "exception" and i == 100:
            raise RuntimeError("boom in the loop")
""")


def _collect(bus, out: list, running) -> None:
    while running.is_set():
        m = bus.recv(timeout=0.01)
        if m is not None:
            out.append(m)


@pytest.mark.parametrize("how", ["sigterm", "exception"])
def test_exit_paths_of_a_driver_process_disable_the_motor(group, how):
    grp, port = group
    sim = sim_process("mit", grp, port, "--timeout-s", "0")   # CubeMars-like: never stops itself
    spy = can.Bus(interface="udp_multicast", channel=grp, port=port)
    drv = start(["-c", DRIVER, grp, str(port), how])
    seen: list = []
    reading = threading.Event()
    # read the spy all the time: at ~2000 frames/s its socket buffer would overflow while the
    # driver process winds down, dropping exactly the last frames (the disable)
    try:
        wait_line(drv, "enabled")
        if how == "sigterm":
            time.sleep(0.1)
        drain(spy, 0.0)                 # what came before (the enable sequence) does not count
        reading.set()
        reader_loop = threading.Thread(target=_collect, args=(spy, seen, reading), daemon=True)
        reader_loop.start()
        if how == "sigterm":
            drv.send_signal(signal.SIGTERM)
        rc = drv.wait(timeout=10)
        time.sleep(0.2)
        reading.clear()
        reader_loop.join(timeout=2)
        msgs = seen
        assert rc == (143 if how == "sigterm" else 1), drv.stderr.read()
        assert any(x.arbitration_id == 0x001 and bytes(x.data) == mit.DISABLE for x in msgs)
        if how == "exception":
            assert "boom in the loop" in drv.stderr.read()
    finally:
        if drv.poll() is None:
            drv.kill()
        drv.communicate(timeout=10)
        spy.shutdown()
        stop(sim)


def test_one_drive_host_thread_answers_two_buses_like_two_drives(group):
    """`sim.drives.host.DriveHost`: one thread, select() over both buses' sockets; each driver sees
    its own drive move, and each drive its driver's disable."""
    from sim.drives.host import DriveHost, drive_class
    SimMitMotor, SimOdrive = drive_class("mit"), drive_class("odrive")

    grp, port = group
    # a reply timeout beyond a loaded host's stalls: a missed reply then is one the host thread
    # did not send, which is what this test is about
    # (and the drives' own watchdogs, the host's and the Damiao TIMEOUT given at enable)
    slow = dict(reply_timeout_s=0.3, sim__timeout_s=0.5, watchdog_timeout_s=0.5,
                drive_timeout_ms=500)
    cfgs = {"mit": udp_cfg(grp, port, profile="dm-j4310", **slow),
            "odrive": udp_cfg(grp, port + 1, profile="dm-j4310", **slow)}
    host = DriveHost([SimMitMotor(cfgs["mit"]), SimOdrive(cfgs["odrive"])]).start()
    try:
        with MitMotor(cfgs["mit"], "master") as a, OdriveMotor(cfgs["odrive"], "slave") as b:
            a.enable()
            b.enable()
            x0 = (a.read().position, b.read().position)
            # 1.5 s of a 1-kHz loop, or 600 commands each if a loaded host runs it slower
            t0 = time.perf_counter()
            end = t0 + 20.0
            while time.perf_counter() < end and (time.perf_counter() < t0 + 1.5 or min(
                    m.status()["sent"] for m in (a, b)) < 600):
                for m, u in ((a, 0.25), (b, -0.25)):
                    m.read()
                    m.command(u)
                time.sleep(0.001)
            fa, fb = a.read(), b.read()
            assert fa.position > x0[0] + 0.2 and fb.position < x0[1] - 0.2     # each its own way
            for m in (a, b):
                assert m.status()["missed"] <= m.status()["sent"] // 10 and not m.read().fault
        time.sleep(0.2)
        assert [d.is_enabled() for d in host.motors] == [False, False]        # both disabled
        assert all(d.received > 500 for d in host.motors)
    finally:
        host.stop()


def test_the_echo_free_bus_never_hears_itself_and_interoperates_with_python_can(group):
    """Its own frames are dropped by the kernel; a plain python-can udp_multicast bus on the
    group still sees them, and its frames reach the echo-free bus."""
    from common.motors.driver import open_bus
    from common.motors.udp_bus import EchoFreeUdpMulticastBus
    grp, port = group
    quiet = open_bus(udp_cfg(grp, port).can)
    plain = can.Bus(interface="udp_multicast", channel=grp, port=port)
    try:
        assert isinstance(quiet, EchoFreeUdpMulticastBus)
        for i in range(5):
            quiet.send(can.Message(arbitration_id=0x100 + i, data=bytes([i] * 8),
                                   is_extended_id=False), timeout=0.1)
        plain.send(can.Message(arbitration_id=0x7, data=b"\x01\x02", is_extended_id=False))
        heard = drain(plain, 0.3)
        assert [(m.arbitration_id, bytes(m.data)) for m in heard] == \
            [(0x100 + i, bytes([i] * 8)) for i in range(5)] + [(0x7, b"\x01\x02")]
        got = drain(quiet, 0.3)
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x7, b"\x01\x02")]
        classic = EchoFreeUdpMulticastBus(grp, port=port, fd=False)
        try:
            with pytest.raises(can.CanOperationError):
                classic.send(can.Message(arbitration_id=1, data=bytes(12), is_fd=True))
        finally:
            classic.shutdown()
    finally:
        quiet.shutdown()
        quiet.shutdown()                 # idempotent
        plain.shutdown()


def test_udp_drop_own_frames_off_gives_python_cans_bus_and_its_echo(group):
    from common.motors.driver import open_bus
    from common.motors.udp_bus import EchoFreeUdpMulticastBus
    grp, port = group
    bus = open_bus(udp_cfg(grp, port, udp_drop_own_frames=False).can)
    try:
        assert not isinstance(bus, EchoFreeUdpMulticastBus)
        bus.send(can.Message(arbitration_id=0x55, data=bytes(8), is_extended_id=False))
        assert [m.arbitration_id for m in drain(bus, 0.3)] == [0x55]
    finally:
        bus.shutdown()
