"""Issue 18's probes against a real real-time stack, one fresh stack per probe; prints a table.

    python -m benchmarks.edge_probes [--instance N] [--only NAME ...]

Run it with PYTHONPATH at a checkout to probe that checkout (it uses only what both the code
before issue 18 and after it have: sitl.stack.Stack, gcs.client, landing_contract.mavudp).
Each probe reports whether the stack survived, and what it measured. Timings are upper bounds
on a loaded machine.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gcs.client import GroundStation
from landing_contract import hil
from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import MavUdp
from landing_contract.ports import Ports
from sitl.stack import Stack

NAN, INF = math.nan, math.inf


def udp_ports(pid: int) -> set[int]:
    """Local UDP ports of a process's sockets (/proc, no psutil)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            link = os.readlink(fd)
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    ports = set()
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        f = line.split()
        if f[9] in inodes:
            ports.add(int(f[1].split(":")[1], 16))
    return ports


class Probe:
    def __init__(self, n: int):
        self.n, self.ports = n, Ports(n)
        self.stack = Stack(n, "realtime", "baseline", quiet=True)
        self.stack.start()
        self.gs = GroundStation(self.ports)
        self.gs.wait_heartbeat(40)
        self.raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.mav = d.MAVLink(None, srcSystem=255, srcComponent=190)
        self.hilmav = d.MAVLink(None, srcSystem=hil.SYSTEM, srcComponent=hil.COMP_VEHICLE)
        self.t0 = time.monotonic()

    def send(self, msg_or_bytes, port: int, mav=None) -> None:
        data = msg_or_bytes if isinstance(msg_or_bytes, bytes) else msg_or_bytes.pack(mav or self.mav)
        try:
            self.raw.sendto(data, ("127.0.0.1", port))
        except OSError:
            pass

    def autopilot_hil_port(self) -> int:
        pid = self.stack.procs["autopilot"].pid
        p = udp_ports(pid) - {self.ports.autopilot_gcs}
        return min(p)

    def watch(self, seconds: float) -> tuple[str, float | None]:
        """('survived' | 'crashed: ...', seconds until a process died)."""
        end = time.monotonic() + seconds
        t0 = time.monotonic()
        while time.monotonic() < end:
            dead = self.stack.dead()
            if dead:
                return f"crashed ({dead[0]}: {dead[2][:60]})", time.monotonic() - t0
            self.gs.poll(0.02)
        return "survived", None

    def position_finite(self, timeout: float = 3.0) -> bool | None:
        self.gs.latest.pop("LOCAL_POSITION_NED", None)
        end = time.monotonic() + timeout
        while time.monotonic() < end and "LOCAL_POSITION_NED" not in self.gs.latest:
            self.gs.poll(0.02)
        m = self.gs.latest.get("LOCAL_POSITION_NED")
        return None if m is None else all(math.isfinite(getattr(m, k)) for k in ("x", "y", "z", "vx"))

    def armed(self) -> bool:
        self.gs.heartbeat = None
        self.gs.wait_heartbeat(3)
        return bool(self.gs.heartbeat.base_mode & d.MAV_MODE_FLAG_SAFETY_ARMED)

    def close(self) -> None:
        self.gs.close()
        self.raw.close()
        self.stack.stop()


def cmd(c, *p):
    p = list(p) + [0.0] * (7 - len(p))
    return d.MAVLink_command_long_message(1, 1, c, 0, *p)


def p_command_300_nan(pr: Probe) -> dict:
    pr.send(cmd(300, NAN), pr.ports.autopilot_gcs)
    out, t = pr.watch(3)
    return {"result": out, "detect_s": t}


def p_command_176_inf(pr: Probe) -> dict:
    pr.send(cmd(d.MAV_CMD_DO_SET_MODE, 1.0, INF), pr.ports.autopilot_gcs)
    out, t = pr.watch(3)
    return {"result": out, "detect_s": t}


def p_param_set_nan(pr: Probe) -> dict:
    pr.send(d.MAVLink_param_set_message(1, 1, b"CTRL_VARIANT", NAN, 9), pr.ports.autopilot_gcs)
    out, t = pr.watch(3)
    return {"result": out, "detect_s": t}


def p_hil_sensor_nan_stranger(pr: Probe) -> dict:
    port = pr.autopilot_hil_port()
    for k in range(200):
        t_us = 10**9 + k * 1000
        pr.send(b"".join(m.pack(pr.hilmav) for m in (
            d.MAVLink_hil_sensor_message(t_us, *[NAN] * 13, hil.SENSOR_FIELDS, 0),
            d.MAVLink_odometry_message(t_us, 1, 12, NAN, NAN, NAN, [NAN] * 4, NAN, NAN, NAN, NAN, NAN, NAN,
                                       [NAN] * 21, [NAN] * 21, 0, 0, 100),
            d.MAVLink_landing_gear_switches_message(t_us, 0))), port)
        time.sleep(0.005)
    out, t = pr.watch(3)
    return {"result": out, "detect_s": t, "position_finite": pr.position_finite() if not t else None}


def p_actuator_nan_stranger(pr: Probe) -> dict:
    amav = d.MAVLink(None, srcSystem=hil.SYSTEM, srcComponent=hil.COMP_AUTOPILOT)
    for k in range(1000):                                     # 1 kHz for 1 s
        pr.send(d.MAVLink_hil_actuator_controls_message(1, [NAN] * 16, 128, 0), pr.ports.hil, amav)
        time.sleep(0.001)
    out, t = pr.watch(2)
    return {"result": out, "detect_s": t, "position_finite": pr.position_finite() if not t else None}


def p_reset_bit_stranger(pr: Probe) -> dict:
    pr.gs.command(d.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    pr.send(hil.reset_message(0).pack(pr.hilmav), pr.autopilot_hil_port())
    time.sleep(0.5)
    out, t = pr.watch(1)
    return {"result": out, "armed_after": pr.armed() if not t else None}


def p_stray_traffic_vehicle(pr: Probe) -> dict:
    s = MavUdp.ephemeral(7, 7)
    got = 0
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        s.send([d.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)], ("127.0.0.1", pr.ports.hil))
        time.sleep(0.01)
        while True:
            try:
                s.sock.recvfrom(65535)
                got += 1
            except BlockingIOError:
                break
    s.close()
    out, t = pr.watch(3)
    return {"result": out, "detect_s": t, "sensor_datagrams_diverted": got}


def p_unsigned_arm(pr: Probe) -> dict:
    s = MavUdp.ephemeral(200, 1)
    s.send([cmd(d.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)], ("127.0.0.1", pr.ports.autopilot_gcs))
    time.sleep(0.5)
    s.close()
    return {"result": pr.watch(0.5)[0], "armed_after": pr.armed()}


def p_bus_pause_foreign(pr: Probe) -> dict:
    from landing_contract import bus
    session = bus.open_client(pr.ports)
    reply = None
    try:
        for r in session.get(f"sitl/{pr.n}/control/pause", payload=b"{}", timeout=3.0):
            if r.ok is not None:
                reply = json.loads(r.ok.payload.to_bytes())
        session.get(f"sitl/{pr.n}/control/resume", payload=b"{}", timeout=1.0)
    finally:
        session.close()
    return {"result": pr.watch(0.5)[0], "pause_accepted": bool(reply and reply.get("ok"))}


def p_oversized(pr: Probe, rate: float = 200.0, seconds: float = 3.0) -> dict:
    junk = b"\xfd" * 65000
    gaps, last = [], pr.gs.last_heartbeat
    end = time.monotonic() + seconds
    n = 0
    while time.monotonic() < end:
        pr.send(junk, pr.ports.autopilot_gcs)
        pr.send(junk, pr.ports.hil)
        n += 2
        pr.gs.poll(0.0)
        if pr.gs.last_heartbeat != last:
            gaps.append(pr.gs.last_heartbeat - last)
            last = pr.gs.last_heartbeat
        time.sleep(1.0 / rate)
    out, t = pr.watch(3)
    return {"result": out, "detect_s": t, "datagrams": n, "rate_per_s": round(n / seconds),
            "max_heartbeat_gap_s": round(max(gaps), 2) if gaps else None}


PROBES = {f.__name__[2:]: f for f in (p_command_300_nan, p_command_176_inf, p_param_set_nan,
                                      p_hil_sensor_nan_stranger, p_actuator_nan_stranger,
                                      p_reset_bit_stranger, p_stray_traffic_vehicle, p_unsigned_arm,
                                      p_bus_pause_foreign, p_oversized)}


def scenario_probes(log_dir: Path) -> dict:
    """Bad scenario input through `gcs land`: time to the error, processes started, log left."""
    out = {}
    bad = {"altitude_nan": "[mission]\naltitude = nan\n", "horizon_nan": "[episode]\nhorizon_s = nan\n",
           "unknown_controller": '[controller]\nvariant = "nope"\n', "param_NOPE": None}
    for name, text in bad.items():
        d_ = log_dir / name
        d_.mkdir(parents=True)
        args = [sys.executable, "-m", "gcs.cli", "land", "--log-dir", str(d_)]
        if name != "unknown_controller":
            args += ["--controller", "baseline"]
        if text is None:
            args += ["--param", "NOPE=1"]
        else:
            f = d_ / "s.toml"
            f.write_text(text)
            args += ["--scenario", str(f)]
        if name == "altitude_nan":
            args += ["--exit-zero"]
        t0 = time.monotonic()
        try:
            r = subprocess.run(args, capture_output=True, text=True, timeout=60)
            code, err = r.returncode, (r.stderr.strip().splitlines() or [""])[0][:90]
        except subprocess.TimeoutExpired:
            code, err = "timeout (flew)", ""
        out[name] = {"exit": code, "detect_s": round(time.monotonic() - t0, 1),
                     "log_left": bool(list(d_.glob("*.mcap"))), "message": err}
    return out


def killed_land(log_dir: Path, n: int) -> dict:
    """SIGKILL `gcs land` 2.5 s into its flight: stack processes left 3 s later, salvage."""
    p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "land", "--instance", str(n), "--controller",
                          "baseline", "--log-dir", str(log_dir)], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    for line in p.stdout:
        if "gcs: flying" in line:
            break
    seen: dict = {}
    session, _sub = listen_arrivals(Ports(n), seen)
    time.sleep(2.5)                    # mid-flight at ~3x real time
    t_kill = time.monotonic()
    pids = {}
    try:
        pids = json.loads((Path(os.environ.get("SITL_RUN_DIR", Path(tempfile.gettempdir()) / "incline-sitl"))
                           / f"stack-{n}.json").read_text())
    except OSError:
        pass
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    session.close()
    time.sleep(3.0)
    left = [k for k, pid in pids.items() if Path(f"/proc/{pid}").exists()
            and Path(f"/proc/{pid}/stat").read_text().split(")")[1].split()[0] != "Z"]
    for k in left:
        os.killpg(pids[k], signal.SIGKILL)
    (log,) = log_dir.glob("*.mcap")
    score = subprocess.run([sys.executable, "-m", "gcs.cli", "score", str(log)], capture_output=True, text=True)
    import importlib.util                  # issue 18's reader from this file's checkout, on either log
    spec = importlib.util.spec_from_file_location("salvage", Path(__file__).parents[1] / "gcs" / "salvage.py")
    salvage = sys.modules["salvage"] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(salvage)
    s = salvage.read(log)
    got = {(s.channels[r.channel_id].topic.split("/", 3)[3], r.sequence) for r in s.records
           if hasattr(r, "channel_id")}
    before = {k for k, t in seen.items() if t < t_kill - 1.0}
    return {"published_before_last_s": len(before),
            "salvaged_fraction": round(len(before & got) / max(len(before), 1), 4),
            "alive_after_3s": left, "score_exit": score.returncode,
            "score_traceback": "Traceback" in score.stderr, "intact_chunks": s.chunks,
            "messages_recovered": s.messages, "flight_metadata": any(getattr(r, "name", "") == "flight"
                                                                    for r in s.records)}


def listen_arrivals(ports: Ports, seen: dict):
    """A zenoh peer of the stack's bus noting in `seen` when each (key, seq) first arrived;
    returns (session, subscriber)."""
    import threading

    from landing_contract import bus
    session = bus.open_client(ports)
    lock = threading.Lock()

    def on(suffix: str, payload: bytes) -> None:
        if suffix.startswith("control/"):
            return
        now = time.monotonic()
        for raw in bus.split(payload):
            try:
                s = bus.decode(raw)
            except ValueError:
                continue
            with lock:
                seen.setdefault((suffix, int(s.get("seq", 0)) & 0xFFFFFFFF), now)
    return session, bus.subscribe_all(session, ports.instance, on)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="benchmarks.edge_probes", description=__doc__)
    ap.add_argument("--instance", type=int, default=33)
    ap.add_argument("--only", nargs="*")
    a = ap.parse_args(argv)
    results = {}
    for name, f in PROBES.items():
        if a.only and name not in a.only:
            continue
        pr = Probe(a.instance)
        try:
            results[name] = f(pr)
        except Exception as e:                 # a probe that cannot run says why, in its row
            results[name] = {"result": f"probe failed: {type(e).__name__}: {e}"[:100]}
        finally:
            pr.close()
        print(f"{name:32s} {json.dumps(results[name], default=str)}", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="edge-probes-"))
    if not a.only or "scenario" in a.only:
        for k, v in scenario_probes(tmp / "sc").items():
            print(f"{'scenario_' + k:32s} {json.dumps(v, default=str)}", flush=True)
    if not a.only or "killed_land" in a.only:
        (tmp / "kl").mkdir()
        print(f"{'killed_land':32s} {json.dumps(killed_land(tmp / 'kl', a.instance), default=str)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
