"""MAVLink 2 over UDP for every process: one socket, the project dialect, batched sends.

Several messages of one cycle go out in one datagram (MAVLink frames are self-delimiting), so a
lockstep step costs one `sendto` per direction.
"""
from __future__ import annotations

import select
import socket
from typing import Iterable

from .mavlink import incline_landing as dialect
from .ports import HOST, bind_udp

Address = tuple[str, int]


class MavUdp:
    def __init__(self, sock: socket.socket, system: int, component: int):
        self.sock = sock
        self.mav = dialect.MAVLink(None, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True
        self._rx: dict[Address, dialect.MAVLink] = {}
        self.frames_out = 0
        self.frames_in = 0

    @classmethod
    def bind(cls, port: int, system: int, component: int, what: str = "") -> "MavUdp":
        return cls(bind_udp(port, what=what), system, component)

    @classmethod
    def ephemeral(cls, system: int, component: int) -> "MavUdp":
        return cls(bind_udp(0), system, component)

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def pack(self, msgs: Iterable) -> bytes:
        out = b"".join(m.pack(self.mav) for m in msgs)
        return out

    def send(self, msgs: Iterable, addr: Address) -> bytes:
        data = self.pack(msgs)
        try:
            self.sock.sendto(data, addr)
        except (ConnectionRefusedError, BlockingIOError):
            pass          # peer not (yet) listening: UDP semantics, the liveness check decides
        self.frames_out += 1
        return data

    def send_raw(self, data: bytes, addr: Address) -> None:
        try:
            self.sock.sendto(data, addr)
        except (ConnectionRefusedError, BlockingIOError):
            pass
        self.frames_out += 1

    def wait(self, timeout: float) -> bool:
        r, _, _ = select.select([self.sock], [], [], max(timeout, 0.0))
        return bool(r)

    def recv(self) -> list[tuple[object, Address, bytes]]:
        """Every message waiting now: (message, sender, raw frame bytes)."""
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, ConnectionRefusedError):
                return out
            parser = self._rx.get(addr)
            if parser is None:
                parser = self._rx[addr] = dialect.MAVLink(None)
                parser.robust_parsing = True
            msgs = parser.parse_buffer(data) or []
            self.frames_in += 1
            for m in msgs:
                if m.get_type() != "BAD_DATA":
                    out.append((m, addr, bytes(m.get_msgbuf())))

    def close(self) -> None:
        self.sock.close()


def local(port: int) -> Address:
    return (HOST, port)
