"""What a real-time loop asks of the operating system, and the absolute-deadline wait it runs on.

A 1 kHz loop on a 2-core machine holds its period only if nothing else can take its core when
its deadline comes: the real-time scheduling class (SCHED_FIFO outranks every ordinary process,
a CPU hog included), a core of its own (affinity: the vehicle and the autopilot each keep their
caches), memory locked (no page faults in the loop) and the garbage collector kept from walking
the start-up heap. Each is tried; what was not permitted is said in the process's one line and
the loop runs without it. Only the calling thread (the loop) gets the class and the core: the
bus's worker threads, started before, keep the ordinary class.

Both clocks also ask the kernel's PM QoS for a CPU wake-up latency of 0 µs (`/dev/cpu_dma_latency`,
held open for the process's life), so an idle CPU polls instead of halting. On a virtual machine
a halted vCPU must be woken by the host: a datagram to a sleeping process then cost its sender
35 µs in sendto and 150 µs to the round trip; polling, 10 µs and 27 µs. The price is CPUs that
spin while idle, for as long as a stack runs.

`SITL_RT=0` switches all of it off (a shared machine where a user does not want real-time
priorities); lockstep never asks for it: its loops wait on each other, not on the clock.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import time
from dataclasses import dataclass

#: SCHED_FIFO priorities: the vehicle (the clock of a real-time flight) one above the autopilot,
#: both above every ordinary process and below the kernel's per-CPU threads (99)
PRIORITY = {"vehicle": 80, "autopilot": 79}
#: the core each loop is pinned to (modulo the cores this process may use)
CORE = {"vehicle": 0, "autopilot": 1}
#: the last part of a wait is spun, not slept: a sleep wakes 50-100 µs late on a loaded kernel
SPIN_S = 150e-6
_MCL_CURRENT, _MCL_FUTURE = 1, 2


@dataclass
class Grant:
    """What the operating system granted one loop (`line()` says it in one sentence)."""
    role: str
    policy: str = "SCHED_OTHER"
    priority: int = 0
    cpu: int | None = None
    memory_locked: bool = False
    gc_frozen: bool = False
    refused: tuple[str, ...] = ()
    wake_latency_zero: bool = False     # /dev/cpu_dma_latency held at 0 µs
    lockstep: bool = False              # `lockstep`'s grant: no real-time class was asked for

    def line(self) -> str:
        wake = "idle CPUs polling (wake-up latency 0 us)" if self.wake_latency_zero else "idle CPUs may halt"
        if self.lockstep:                  # only the wake-up latency was asked for
            got = [wake]
        else:
            got = [f"{self.policy}" + (f" priority {self.priority}" if self.priority else ""),
                   f"on CPU {self.cpu}" if self.cpu is not None else "on any CPU",
                   "memory locked" if self.memory_locked else "memory not locked"]
            if self.gc_frozen:
                got.append("start-up heap frozen for the GC")
            got.append(wake)
        s = f"{self.role} {'lockstep' if self.lockstep else 'real time'}: " + ", ".join(got)
        if self.refused:
            s += " (not permitted: " + "; ".join(self.refused) + ")"
        return s


def _mlockall() -> str | None:
    """Lock present and future pages (MCL_FUTURE falls back to MCL_CURRENT); None or why not."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError as e:
        return f"mlockall: {e}"
    for flags in (_MCL_CURRENT | _MCL_FUTURE, _MCL_CURRENT):
        if libc.mlockall(flags) == 0:
            return None
    return f"mlockall: {os.strerror(ctypes.get_errno())}"


_QOS_FD: int | None = None


def _wake_latency_zero() -> str | None:
    """Hold the PM QoS CPU wake-up latency at 0 µs for this process's life; None or why not."""
    global _QOS_FD
    if _QOS_FD is None:
        try:
            fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
        except OSError as e:
            return f"cpu_dma_latency: {e.strerror}"
        try:
            os.write(fd, (0).to_bytes(4, "little", signed=True))
        except OSError as e:
            os.close(fd)
            return f"cpu_dma_latency: {e.strerror}"
        _QOS_FD = fd                       # closing it would drop the request
    return None


def lockstep(role: str, enabled: bool | None = None) -> Grant:
    """Lockstep: only the wake-up latency (the loops wait on each other's datagrams)."""
    g = Grant(role, lockstep=True)
    if enabled is None:
        enabled = os.environ.get("SITL_RT", "1") != "0"
    if not enabled:
        g.refused = ("switched off by SITL_RT=0",)
        return g
    why = _wake_latency_zero()
    g.wake_latency_zero = why is None
    g.refused = () if why is None else (why,)
    return g


def acquire(role: str, enabled: bool | None = None) -> Grant:
    """Ask for the real-time class, a core, locked memory and a frozen heap for this thread."""
    g = Grant(role)
    if enabled is None:
        enabled = os.environ.get("SITL_RT", "1") != "0"
    if not enabled:
        g.refused = ("switched off by SITL_RT=0",)
        return g
    refused = []
    prio = PRIORITY.get(role, 70)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        g.policy, g.priority = "SCHED_FIFO", prio
    except (OSError, AttributeError) as e:
        refused.append(f"SCHED_FIFO: {getattr(e, 'strerror', None) or e}")
    try:
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) > 1:               # one core only: pinning would gain nothing
            cpu = cpus[CORE.get(role, 0) % len(cpus)]
            os.sched_setaffinity(0, {cpu})
            g.cpu = cpu
    except (OSError, AttributeError) as e:
        refused.append(f"affinity: {getattr(e, 'strerror', None) or e}")
    why = _mlockall()
    if why is None:
        g.memory_locked = True
    else:
        refused.append(why)
    why = _wake_latency_zero()
    if why is None:
        g.wake_latency_zero = True
    else:
        refused.append(why)
    gc.collect()
    gc.freeze()                         # the start-up heap is never walked again by the GC
    g.gc_frozen = True
    g.refused = tuple(refused)
    return g


class Deadlines:
    """A periodic schedule on absolute deadlines: `wait()` returns at the next deadline (slept
    until `SPIN_S` before it, spun after), so lateness never accumulates into the period."""

    __slots__ = ("period", "next", "spin", "_clock", "_sleep")

    def __init__(self, period: float, spin: float = SPIN_S, clock=time.monotonic, sleep=time.sleep):
        self.period, self.spin, self._clock, self._sleep = float(period), float(spin), clock, sleep
        self.next = clock() + self.period

    def wait(self) -> float:
        """Wait for the next deadline; returns how late it was reached [s] (0 when on time)."""
        clock = self._clock
        nxt = self.next
        rest = nxt - clock() - self.spin
        if rest > 0.0:
            self._sleep(rest)
        while True:
            now = clock()
            if now >= nxt:
                break
        late = now - nxt
        # far behind (a stall): start again from now rather than running a burst to catch up
        self.next = nxt + self.period if late < 100 * self.period else now + self.period
        return late

    def restart(self) -> None:
        self.next = self._clock() + self.period

