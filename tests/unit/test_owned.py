"""sitl/owned.py: a process started through it is killed by the kernel when its owner dies,
whatever killed the owner (here SIGKILL, which the owner cannot act on)."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path


def test_the_child_dies_with_its_owner(tmp_path):
    pidfile = tmp_path / "child"
    owner = subprocess.Popen([sys.executable, "-c", f"""
import os, subprocess, sys, time
c = subprocess.Popen([sys.executable, "-m", "sitl.owned", str(os.getpid()), "/bin/sleep", "60"])
open({str(pidfile)!r}, "w").write(str(c.pid))
time.sleep(60)
"""])
    end = time.monotonic() + 10
    while time.monotonic() < end and not (pidfile.exists() and pidfile.read_text()):
        time.sleep(0.02)
    child = int(pidfile.read_text())
    while time.monotonic() < end and b"sleep" not in Path(f"/proc/{child}/cmdline").read_bytes():
        time.sleep(0.02)                            # exec'd: it is `sleep` now, same pid
    os.kill(owner.pid, signal.SIGKILL)
    owner.wait()
    end = time.monotonic() + 3
    while time.monotonic() < end and Path(f"/proc/{child}").exists():
        try:
            if Path(f"/proc/{child}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                break
        except OSError:
            break
        time.sleep(0.02)
    alive = Path(f"/proc/{child}").exists() and \
        Path(f"/proc/{child}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    if alive:
        os.kill(child, signal.SIGKILL)
    assert not alive
