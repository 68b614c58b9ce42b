"""The port plan. Defaults follow PX4 SITL so ground stations work unconfigured; every port moves
by the instance number N, so stacks 0, 1, 2, ... run side by side (as PX4's multi-vehicle SITL).

| link | default | who binds |
|---|---|---|
| HIL link (vehicle <-> autopilot, MAVLink 2/UDP) | 4560 + N | vehicle |
| HIL link, autopilot end (the vehicle's only peer) | 4660 + N | autopilot |
| GCS link, autopilot end | 18570 + N | autopilot |
| GCS link, ground-station end (QGC/MAVProxy listen here) | 14550 + N | ground station |
| offboard API end (MAVSDK's default) | 14540 + N, N < 10; 14700 + N beyond | API client |
| telemetry bus (zenoh, TCP on loopback): vehicle / autopilot / recorder | 7447 / 7547 / 7647 + N | each process |
"""
from __future__ import annotations

import fcntl
import os
import socket
import tempfile
from dataclasses import dataclass
from pathlib import Path

MAX_INSTANCES = 100
HOST = "127.0.0.1"
#: run directory: the stacks' pid and stderr files (tests move it into their checkout)
DEFAULT_RUN_DIR = Path(tempfile.gettempdir()) / "incline-sitl"
RUN_DIR = Path(os.environ.get("SITL_RUN_DIR", DEFAULT_RUN_DIR))
#: the instance claims are machine-wide, whatever RUN_DIR a checkout or test run uses
CLAIM_DIR = Path(tempfile.gettempdir()) / "incline-sitl-claims"
_CLAIMS: dict[int, int] = {}          # instance -> fd of its held lock file (this process)


@dataclass(frozen=True)
class Ports:
    instance: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.instance < MAX_INSTANCES:
            raise ValueError(f"instance must be in 0..{MAX_INSTANCES - 1}, got {self.instance}")

    @property
    def hil(self) -> int:
        return 4560 + self.instance

    @property
    def autopilot_hil(self) -> int:
        return 4660 + self.instance

    @property
    def autopilot_gcs(self) -> int:
        return 18570 + self.instance

    @property
    def gcs(self) -> int:
        return 14550 + self.instance

    @property
    def offboard(self) -> int:
        # PX4's 14540 + N overlaps the ground stations' 14550 + N from N = 10 on: instance 70's
        # autopilot would stream to instance 60's ground station
        return 14540 + self.instance if self.instance < 10 else 14700 + self.instance

    @property
    def bus_vehicle(self) -> int:
        return 7447 + self.instance

    @property
    def bus_autopilot(self) -> int:
        return 7547 + self.instance

    @property
    def bus_recorder(self) -> int:
        return 7647 + self.instance

    def bus_endpoint(self, port: int) -> str:
        return f"tcp/{HOST}:{port}"

    def all(self) -> dict[str, int]:
        """Every port of the instance, by link."""
        return {"hil": self.hil, "autopilot_hil": self.autopilot_hil, "autopilot_gcs": self.autopilot_gcs, "gcs": self.gcs,
                "offboard": self.offboard, "bus_vehicle": self.bus_vehicle,
                "bus_autopilot": self.bus_autopilot, "bus_recorder": self.bus_recorder}

    def bus_peers(self) -> list[str]:
        return [self.bus_endpoint(p) for p in (self.bus_vehicle, self.bus_autopilot, self.bus_recorder)]


class PortBusy(RuntimeError):
    pass


def bind_udp(port: int, host: str = HOST, what: str = "") -> socket.socket:
    """A non-blocking UDP socket bound to host:port, or one clear sentence if the port is taken."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    try:
        s.bind((host, port))
    except OSError as e:
        s.close()
        raise PortBusy(f"UDP port {port}{' (' + what + ')' if what else ''} on {host} is in use"
                       f" ({e.strerror}): stop the other stack (`sitl down`) or pick another"
                       f" --instance") from None
    s.setblocking(False)
    return s


def _claim(n: int) -> bool:
    """Take instance n's lock file (flock, released by the kernel if the process dies)."""
    if n in _CLAIMS:
        return False
    CLAIM_DIR.mkdir(parents=True, exist_ok=True)
    fd = os.open(CLAIM_DIR / f"instance-{n}.lock", os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return False
    _CLAIMS[n] = fd
    return True


def release_instance(n: int) -> None:
    """Give back an instance taken by `free_instance`."""
    fd = _CLAIMS.pop(n, None)
    if fd is not None:
        os.close(fd)


def free_instance(start: int = 0) -> int:
    """The first instance number not claimed by another process and whose ports can all be
    bound right now; it stays claimed for this process until `release_instance`. The claim
    closes the race of two flights started at once picking the same free ports (they then
    received each other's MAVLink commands: a flight was disarmed by the other's end)."""
    for n in range(start, MAX_INSTANCES):
        if not _claim(n):
            continue
        p = Ports(n)
        socks = []
        try:
            for port in (p.hil, p.autopilot_hil, p.autopilot_gcs, p.gcs):
                socks.append(bind_udp(port))
            for port in (p.bus_vehicle, p.bus_autopilot, p.bus_recorder):
                t = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                t.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # as zenoh binds
                socks.append(t)
                t.bind((HOST, port))
            return n
        except (PortBusy, OSError):
            release_instance(n)
            continue
        finally:
            for s in socks:
                s.close()
    raise PortBusy("no free stack instance: every port block 0..99 is in use")
