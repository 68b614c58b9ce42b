"""Start and stop one stack (vehicle + autopilot processes) on this machine.

Used by `sitl up` and by `gcs land` (which starts its own lockstep stack unless --connect).
Each process is a child in its own process group; `stop` sends SIGINT, waits, then kills.
A pid file per instance under the run directory lets `sitl down` stop a stack started elsewhere.

The processes die with their owner, whatever killed it: each asks the kernel for SIGKILL when
the process that started it ends (Linux's PR_SET_PDEATHSIG, set by `sitl.owned` before it
becomes the process). Before a stack starts on an
instance, a live stack there (pid file or not: an orphan from elsewhere) is reported in one
sentence and a stale pid file is removed.
"""
from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from landing_contract.bus import TOKEN_ENV, new_token, token_file
from landing_contract.host import stack_math_env
from landing_contract.mavudp import SIGNING_KEY_ENV, load_key
from landing_contract.ports import DEFAULT_RUN_DIR, RUN_DIR, Ports

PR_SET_PDEATHSIG = 1
MODULES = ("sitl.vehicle", "autopilot")      # `python -m` of a stack's processes
#: set by `Stack.start` in its processes' environment: the checkout and run directory they
#: belong to, so that `sitl down` stops only its own (`home`)
HOME_ENV = "SITL_STACK_HOME"
CODE_ROOT = Path(__file__).resolve().parents[1]


def home(run_dir: Path = RUN_DIR, root: Path | str = CODE_ROOT) -> str:
    """Who a stack belongs to: its run directory (pid files) and the checkout it runs from."""
    return f"{Path(run_dir).resolve()}:{Path(root).resolve()}"


def home_of(pid: int) -> str | None:
    """The home of a live process (its HOME_ENV, or for one started by hand its SITL_RUN_DIR
    and working directory); None for another user's process or one gone."""
    try:
        if os.stat(f"/proc/{pid}").st_uid != os.getuid():
            return None
        env = dict(e.split(b"=", 1) for e in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
                   if b"=" in e)
        if HOME_ENV.encode() in env:
            return env[HOME_ENV.encode()].decode(errors="replace")
        run = env.get(b"SITL_RUN_DIR")
        return home(Path(run.decode(errors="replace")) if run else DEFAULT_RUN_DIR,
                    os.readlink(f"/proc/{pid}/cwd"))
    except OSError:
        return None


class StackBusy(RuntimeError):
    pass


def die_with_parent(parent: int | None = None, sig: int = signal.SIGKILL) -> None:
    """Ask the kernel to send `sig` to this process when its parent ends (Linux; elsewhere a
    no-op); exits at once if the parent (pid `parent`) is gone already."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if parent is not None and os.getppid() != parent:
        os._exit(1)


def stack_processes(instance: int) -> dict[int, str]:
    """pid -> module of every live stack process of `instance` on this machine (from /proc:
    also the orphans of a stack whose owner was killed, with or without a pid file)."""
    out = {}
    for d in Path("/proc").glob("[0-9]*"):
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in argv]
        if "-m" not in args or "--instance" not in args:
            continue
        mod, i = args[args.index("-m") + 1:][:1], args.index("--instance")
        if mod and mod[0] in MODULES and args[i + 1:i + 2] == [str(instance)]:
            out[int(d.name)] = mod[0]
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:                                   # a zombie is not running
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except (OSError, IndexError):
        return True


def check_instance(instance: int) -> str:
    """Before a stack starts on `instance`: raises StackBusy if one is running there; returns a
    note ('' if nothing to say) when a stale pid file was removed."""
    f = RUN_DIR / f"stack-{instance}.json"
    live = {pid: mod for pid, mod in stack_processes(instance).items() if _alive(pid)}
    if live:
        which = ", ".join(f"{mod} pid {pid}" for pid, mod in sorted(live.items()))
        how = (f"`sitl down --instance {instance}`" if f.exists()
               else f"`sitl down --instance {instance}` (no pid file: an orphan) or kill it")
        raise StackBusy(f"instance {instance} has a stack running already ({which}); stop it with"
                        f" {how}, or pick another --instance")
    token_file(instance).unlink(missing_ok=True)
    if f.exists():
        f.unlink(missing_ok=True)
        return f"removed the stale pid file of instance {instance} (its processes are gone)"
    return ""


@dataclass
class Stack:
    instance: int
    clock: str = "realtime"
    controller: str = "proposed"
    params: dict = field(default_factory=dict)
    scenario: str | None = None
    paused: bool = False
    quiet: bool = False
    signing_key: str | None = None        # key file: the GCS link signs (MAVLink 2 signing)
    token: str | None = None              # the bus control token (set by start)
    procs: dict = field(default_factory=dict)

    @property
    def ports(self) -> Ports:
        return Ports(self.instance)

    def start(self) -> str:
        """Start both processes; returns a note on a stale pid file removed ('' if none)."""
        note = check_instance(self.instance)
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
        env.pop(SIGNING_KEY_ENV, None)
        env[HOME_ENV] = home()
        self.token = new_token(self.instance)          # the bus control's (landing_contract.bus)
        env[TOKEN_ENV] = self.token
        if self.signing_key:
            load_key(self.signing_key)                 # one clear sentence now if unreadable
            env[SIGNING_KEY_ENV] = str(Path(self.signing_key).resolve())
        owner = os.getpid()
        for name, cmd in (("vehicle", vcmd), ("autopilot", acmd)):
            err = open(self.errfile(name), "w")
            self.procs[name] = subprocess.Popen(      # sitl/owned.py: dies with this process
                [py, "-m", "sitl.owned", str(owner), *cmd], stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL if self.quiet else None,
                stderr=err, text=True, start_new_session=True, env=env)
            err.close()
        self.pidfile.write_text(json.dumps({k: p.pid for k, p in self.procs.items()}))
        return note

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
        try:                                  # ours only: never another stack's pid file
            if json.loads(self.pidfile.read_text()) == {k: p.pid for k, p in self.procs.items()}:
                self.pidfile.unlink(missing_ok=True)
                token_file(self.instance).unlink(missing_ok=True)
        except (OSError, ValueError):
            pass
        return codes


def stop_instance(instance: int, timeout: float = 3.0) -> tuple[bool, str]:
    """Stop a stack started by another `sitl up` (from its pid file), or the orphans of one
    whose owner was killed, if they belong to this checkout and run directory (`home`);
    returns (stopped anything, a sentence on live stack processes left alone, or '')."""
    f = RUN_DIR / f"stack-{instance}.json"
    note = ""
    pids = {}
    if f.exists():
        try:
            pids = json.loads(f.read_text())
        except ValueError:
            pass
        pids = {k: p for k, p in pids.items() if isinstance(p, int) and _alive(p)} \
            if isinstance(pids, dict) else {}
        if not pids:                     # stale: its stack is gone (its owner was killed)
            f.unlink(missing_ok=True)
    if not pids:
        live = {pid: mod for pid, mod in stack_processes(instance).items() if _alive(pid)}
        mine = home()
        pids = {mod: pid for pid, mod in live.items() if home_of(pid) == mine}
        others = sorted((pid, mod) for pid, mod in live.items() if pid not in pids.values())
        if others:
            note = (f"left alone {', '.join(f'{mod} pid {pid}' for pid, mod in others)} of instance"
                    f" {instance}: started from another checkout or run directory, or by another"
                    f" user (stop it from there)")
        if not pids:
            return False, note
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
    token_file(instance).unlink(missing_ok=True)
    return True, note
