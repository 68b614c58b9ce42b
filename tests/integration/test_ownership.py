"""Processes die with their owner: SIGKILL `gcs land` or `gcs campaign` mid-flight and no stack
process survives 3 s; a live orphan or a stale pid file on an instance is found before a new
stack starts there."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from landing_contract.ports import RUN_DIR, free_instance, release_instance
from sitl.stack import Stack, StackBusy, check_instance, stack_processes

pytestmark = pytest.mark.integration


def descendants(pid: int) -> set[int]:
    """Every live descendant of pid (from /proc)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").glob("[0-9]*"):
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(d.name))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def running(pids: set[int]) -> set[int]:
    alive = set()
    for p in pids:
        try:
            if Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                alive.add(p)
        except (OSError, IndexError):
            pass
    return alive


def kill_and_watch(p: subprocess.Popen, wait_line: str, settle_s: float) -> tuple[set[int], float]:
    """Read p's output until `wait_line`, let it fly, record its process tree, SIGKILL it; the
    tree's pids still running after 3 s, and how long the tree took to end."""
    for line in p.stdout:
        if wait_line in line:
            break
    time.sleep(settle_s)
    tree = descendants(p.pid)
    assert any("vehicle" in Path(f"/proc/{c}/cmdline").read_bytes().decode(errors="replace")
               for c in running(tree)), "no stack was flying"
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    t0 = time.monotonic()
    while running(tree) and time.monotonic() - t0 < 3.0:
        time.sleep(0.05)
    gone = time.monotonic() - t0
    print(f"\n{p.args[3]}: {len(tree)} processes, all gone {gone:.2f} s after SIGKILL")
    return running(tree), gone


def test_a_killed_gcs_land_leaves_no_process(tmp_path):
    n = free_instance(50)
    release_instance(n)
    p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "land", "--instance", str(n), "--controller",
                          "baseline", "--log-dir", str(tmp_path)], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    left, _ = kill_and_watch(p, "gcs: flying", 2.0)
    assert not left
    assert not stack_processes(n)
    assert check_instance(n) in ("", f"removed the stale pid file of instance {n} (its processes are gone)")
    assert not (RUN_DIR / f"stack-{n}.json").exists()


def test_a_killed_campaign_leaves_no_worker_flying(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[campaign]\n"controller.variant" = ["baseline", "proposed"]\nworkers = 1\n')
    p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "campaign", str(f), "--log-dir", str(tmp_path)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 60
    for line in p.stdout:                           # the banner; then wait for a stack to fly
        if "to fly" in line:
            break
    while time.monotonic() < deadline:
        tree = running(descendants(p.pid))
        if any(b"sitl.vehicle" in Path(f"/proc/{c}/cmdline").read_bytes() for c in tree):
            break
        time.sleep(0.2)
    time.sleep(3.0)
    tree = descendants(p.pid)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    t0 = time.monotonic()
    while running(tree) and time.monotonic() - t0 < 3.0:
        time.sleep(0.05)
    print(f"\ncampaign: {len(tree)} processes, gone {time.monotonic() - t0:.2f} s after SIGKILL")
    assert not running(tree)


def test_a_live_orphan_and_a_stale_pid_file_are_found_before_a_start(tmp_path):
    n = free_instance(55)
    release_instance(n)
    RUN_DIR.mkdir(parents=True, exist_ok=True)
    pidfile = RUN_DIR / f"stack-{n}.json"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    pidfile.write_text(json.dumps({"vehicle": dead.pid, "autopilot": dead.pid}))
    assert "stale pid file" in check_instance(n) and not pidfile.exists()
    orphan = subprocess.Popen([sys.executable, "-m", "sitl.vehicle", "--instance", str(n)],
                              stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        time.sleep(0.5)
        with pytest.raises(StackBusy, match=f"instance {n} has a stack running already"
                                            f" \\(sitl.vehicle pid {orphan.pid}\\)"):
            Stack(n, "lockstep").start()
        r = subprocess.run([sys.executable, "-m", "sitl.cli", "down", "--instance", str(n)],
                           capture_output=True, text=True, timeout=20)
        assert r.returncode == 0
        orphan.wait(5)
    finally:
        if orphan.poll() is None:
            orphan.kill()


def test_sitl_down_without_a_pid_file_leaves_another_checkouts_stack_alone(tmp_path):
    """Two real `sitl up` runs from different run directories (SITL_RUN_DIR) in turn: with no
    pid file here, `sitl down` says what it found and leaves the other stack running; from the
    other's run directory it stops it."""
    n = free_instance(57)
    release_instance(n)
    other = {**os.environ, "SITL_RUN_DIR": str(tmp_path / "other-run")}
    up = subprocess.Popen([sys.executable, "-m", "sitl.cli", "up", "--instance", str(n), "--clock",
                           "lockstep", "--no-foxglove"], env=other, stdout=subprocess.PIPE,
                          stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    try:
        assert "up (lockstep" in up.stdout.readline()
        end = time.monotonic() + 10.0             # until both launchers have exec'd
        while len(theirs := stack_processes(n)) < 2 and time.monotonic() < end:
            time.sleep(0.05)
        assert sorted(theirs.values()) == ["autopilot", "sitl.vehicle"]
        r = subprocess.run([sys.executable, "-m", "sitl.cli", "down", "--instance", str(n)],
                           capture_output=True, text=True, timeout=20)
        assert r.returncode == 1 and "left alone" in r.stderr and "another checkout or run directory" in r.stderr
        assert all(f"pid {pid}" in r.stderr for pid in theirs), r.stderr
        time.sleep(0.5)
        assert stack_processes(n) == theirs and up.poll() is None
        r = subprocess.run([sys.executable, "-m", "sitl.cli", "down", "--instance", str(n)],
                           env=other, capture_output=True, text=True, timeout=20)
        assert r.returncode == 0 and "stopped" in r.stdout, r.stderr
        up.wait(10)
        assert not stack_processes(n)
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
