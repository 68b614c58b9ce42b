"""Start and stop one stack (vehicle + autopilot processes) on this machine.

Used by `sitl up` and by `gcs land` (which starts its own lockstep stack unless --connect).
Each process is a child in its own process group; `stop` sends SIGINT, waits, then kills.
A pid file per instance under the run directory lets `sitl down` stop a stack started elsewhere.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from landing_contract.host import stack_math_env
from landing_contract.ports import RUN_DIR, Ports


@dataclass
class Stack:
    instance: int
    clock: str = "realtime"
    controller: str = "proposed"
    params: dict = field(default_factory=dict)
    scenario: str | None = None
    paused: bool = False
    quiet: bool = False
    procs: dict = field(default_factory=dict)

    @property
    def ports(self) -> Ports:
        return Ports(self.instance)

    def start(self) -> None:
        py = sys.executable
        vcmd = [py, "-m", "sitl.vehicle", "--instance", str(self.instance), "--clock", self.clock]
        if self.scenario:
            vcmd += ["--scenario", self.scenario]
        if self.paused:
            vcmd.append("--paused")
        acmd = [py, "-m", "autopilot", "--instance", str(self.instance), "--clock", self.clock,
                "--controller", self.controller, "--params", json.dumps(self.params)]
        RUN_DIR.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, **stack_math_env()}
        for name, cmd in (("vehicle", vcmd), ("autopilot", acmd)):
            err = open(self.errfile(name), "w")
            self.procs[name] = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL if self.quiet else None,
                stderr=err, text=True, start_new_session=True, env=env)
            err.close()
        self.pidfile.write_text(json.dumps({k: p.pid for k, p in self.procs.items()}))

    @property
    def pidfile(self) -> Path:
        return RUN_DIR / f"stack-{self.instance}.json"

    def errfile(self, name: str) -> Path:
        return RUN_DIR / f"stack-{self.instance}-{name}.err"

    def last_error(self, name: str) -> str:
        try:
            lines = [ln for ln in self.errfile(name).read_text().splitlines()
                     if ln.strip() and not ln.startswith("pybullet build time")]
        except OSError:
            return ""
        return lines[-1] if lines else ""

    def dead(self) -> tuple[str, int, str] | None:
        """(name, exit code, its last stderr line) of the first process that has exited."""
        for name, p in self.procs.items():
            code = p.poll()
            if code is not None:
                return name, code, self.last_error(name)
        return None

    def stop(self, timeout: float = 3.0) -> dict[str, int]:
        codes = {}
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout
        for name, p in self.procs.items():
            try:
                codes[name] = p.wait(max(deadline - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                codes[name] = p.wait()
        self.pidfile.unlink(missing_ok=True)
        return codes


def stop_instance(instance: int, timeout: float = 3.0) -> bool:
    """Stop a stack started by another `sitl up` (from its pid file)."""
    f = RUN_DIR / f"stack-{instance}.json"
    if not f.exists():
        return False
    pids = json.loads(f.read_text())
    f.unlink(missing_ok=True)            # first: tells a watching `sitl up` this is a stop
    for pid in pids.values():
        try:
            os.killpg(pid, signal.SIGINT)
        except (ProcessLookupError, PermissionError):
            pass
    deadline = time.monotonic() + timeout
    for pid in pids.values():
        while time.monotonic() < deadline:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)
        else:
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    f.unlink(missing_ok=True)
    return True
