"""python-can's `udp_multicast` bus without the echo of one's own frames.

python-can's bus sends and receives on one socket bound to the group's port, with multicast
loopback on (the peers may be on this host), so every frame a process sends comes back to it:
`receive_own_messages=True` is refused, yet False does not stop them (STACK-NOTES §3). Each echo
costs a wake-up of a thread waiting on the bus, a receive, a msgpack decode and a `can.Message`,
only to be dropped as foreign — per cycle one for an MIT drive's single frame, two for the ODrive
host's torque + encoder request, one for each simulated drive's reply.

`EchoFreeUdpMulticastBus` sends from a second socket bound to a port of its own and attaches a
classic BPF socket filter (SO_ATTACH_FILTER) to the receiving socket that drops datagrams from
that port, so the kernel discards the echo before anyone is woken. The wire format is python-can's
(the same `pack_message`), so plain `udp_multicast` peers (spies, `can_logger`) interoperate,
and they still see this bus's frames.
"""

from __future__ import annotations

import ctypes
import socket
import struct
from typing import Any

import can
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message

SO_ATTACH_FILTER = 26          # linux/asm-generic/socket.h
# classic BPF opcodes (linux/filter.h); a UDP socket's filter sees the datagram from its UDP header
_LD_H_ABS = 0x28               # BPF_LD | BPF_H | BPF_ABS: A = u16 at k (0: the source port)
_JEQ_K = 0x15                  # BPF_JMP | BPF_JEQ | BPF_K
_RET_K = 0x06                  # BPF_RET | BPF_K: keep k bytes (0 drops the datagram)


def drop_source_port_filter(port: int) -> list[tuple[int, int, int, int]]:
    """The classic BPF program (code, jt, jf, k) that drops UDP datagrams from `port`."""
    return [(_LD_H_ABS, 0, 0, 0),
            (_JEQ_K, 0, 1, port),
            (_RET_K, 0, 0, 0),
            (_RET_K, 0, 0, 0xFFFFFFFF)]


def attach_filter(sock: socket.socket, program: list[tuple[int, int, int, int]]) -> None:
    """SO_ATTACH_FILTER `program` to `sock` (the kernel copies it; the buffer may go after)."""
    code = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *i) for i in program))
    fprog = struct.pack("HL", len(program), ctypes.addressof(code))    # struct sock_fprog
    sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)


class EchoFreeUdpMulticastBus(UdpMulticastBus):
    """`udp_multicast` whose own frames the kernel drops before they reach its receive socket."""

    def __init__(self, channel: str = UdpMulticastBus.DEFAULT_GROUP_IPv6, **kwargs: Any) -> None:
        super().__init__(channel, **kwargs)
        mc = self._multicast
        family = mc._socket.family
        self._tx = socket.socket(family, socket.SOCK_DGRAM)
        try:
            hops = struct.pack("@I", mc.hop_limit)
            if family == socket.AF_INET:
                self._tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, hops)
            else:
                self._tx.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, hops)
            self._tx.bind(("", 0))
            attach_filter(mc._socket, drop_source_port_filter(self._tx.getsockname()[1]))
        except OSError as err:
            self._tx.close()
            super().shutdown()
            raise can.CanInitializationError(
                f"udp_multicast {channel}: cannot set up the sending socket or its echo filter "
                f"({err}); set can.udp_drop_own_frames = false for python-can's bus as is"
            ) from err
        self._dest = (mc.group, mc.port)
        self._tx_timeout: float | None = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd and self.protocol is not can.CanProtocol.CAN_FD:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        data = pack_message(msg)
        if timeout != self._tx_timeout:
            # python-can sets the send's timeout on its one socket, receiving included: a
            # receive that loses a select() race to another thread then ends within it instead
            # of blocking until the next frame; the receiving socket keeps that behaviour
            self._tx_timeout = timeout
            self._tx.settimeout(timeout)
            self._multicast._socket.settimeout(timeout)
        try:
            if self._tx.sendto(data, self._dest) < len(data):
                raise TimeoutError()
        except TimeoutError:
            raise can.CanTimeoutError() from None
        except OSError as err:
            raise can.CanOperationError("failed to send via socket") from err

    def shutdown(self) -> None:
        super().shutdown()
        self._tx.close()
