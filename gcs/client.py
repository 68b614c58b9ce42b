"""A ground station's MAVLink client: heartbeat, commands with acknowledgement, mission upload,
parameters. Every frame received and sent can be handed to the recorder.
"""
from __future__ import annotations

import time
from typing import Callable

from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import MavUdp, local
from landing_contract.ports import Ports

GCS_SYSTEM, GCS_COMPONENT = 255, d.MAV_COMP_ID_MISSIONPLANNER


class LinkError(RuntimeError):
    pass


class GroundStation:
    def __init__(self, ports: Ports, on_frame: Callable[..., None] | None = None,
                 key: bytes | None = None, on_sent: Callable[[bytes], None] | None = None):
        self.link = MavUdp.bind(ports.gcs, GCS_SYSTEM, GCS_COMPONENT, what="ground-station end of the GCS link")
        if key is not None:                   # MAVLink 2 signing (the stack's --signing-key)
            self.link.sign(key)
        self.autopilot = local(ports.autopilot_gcs)
        self.on_frame, self.on_sent = on_frame, on_sent
        self.last_heartbeat = 0.0
        self.heartbeat = None
        self.latest: dict[str, object] = {}
        self.statustext: list[str] = []
        self._inbox: list = []
        self._last_hb_sent = 0.0

    def poll(self, timeout: float = 0.0) -> list:
        if timeout > 0:
            self.link.wait(timeout)
        got = []
        for m, addr, raw in self.link.recv():
            if self.on_frame is not None:
                self.on_frame(raw, message=m)      # decoded once, here
            kind = m.get_type()
            if kind == "HEARTBEAT" and m.get_srcComponent() == d.MAV_COMP_ID_AUTOPILOT1:
                self.last_heartbeat = time.monotonic()
                self.heartbeat = m
            elif kind == "STATUSTEXT":
                self.statustext.append(m.text)
            self.latest[kind] = m
            got.append(m)
        now = time.monotonic()
        if now - self._last_hb_sent > 1.0:
            self._last_hb_sent = now
            self.send(d.MAVLink_heartbeat_message(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        self._inbox.extend(got)
        return got

    def send(self, msg) -> None:
        data = self.link.send([msg], self.autopilot)
        if self.on_sent is not None:
            self.on_sent(data)

    def wait_heartbeat(self, timeout: float, check: Callable[[], None] = lambda: None) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            check()
            self.poll(0.05)
            if self.heartbeat is not None:
                return
        raise LinkError(f"no HEARTBEAT from the autopilot at udp://{self.autopilot[0]}:{self.autopilot[1]}"
                        f" within {timeout:.0f} s")

    def _wait_for(self, pred, timeout: float, what: str):
        end = time.monotonic() + timeout
        while True:
            for i, m in enumerate(self._inbox):
                if pred(m):
                    del self._inbox[: i + 1]
                    return m
            self._inbox.clear()
            if time.monotonic() > end:
                raise LinkError(f"no {what} from the autopilot within {timeout:.1f} s")
            self.poll(0.02)

    def command(self, cmd: int, *params: float, timeout: float = 3.0, retries: int = 3) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries):
            self._inbox.clear()
            self.send(d.MAVLink_command_long_message(1, 1, cmd, attempt, *p))
            try:
                ack = self._wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd,
                                     timeout / retries, f"COMMAND_ACK for command {cmd}")
            except LinkError:
                continue
            if ack.result != d.MAV_RESULT_ACCEPTED:
                why = self.statustext[-1] if self.statustext else ""
                raise LinkError(f"the autopilot refused command {cmd}"
                                f" (result {ack.result}){': ' + why if why else ''}")
            return
        raise LinkError(f"no COMMAND_ACK for command {cmd} after {retries} tries")

    def upload_mission(self, items: list[tuple], timeout: float = 5.0) -> None:
        """items: (command, p1, p2, p3, p4, x, y, z) in local NED."""
        self._inbox.clear()
        self.send(d.MAVLink_mission_count_message(1, 1, len(items), d.MAV_MISSION_TYPE_MISSION))
        while True:
            m = self._wait_for(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"),
                               timeout, "mission request")
            if m.get_type() == "MISSION_ACK":
                if m.type != d.MAV_MISSION_ACCEPTED:
                    raise LinkError(f"the autopilot rejected the mission (MAV_MISSION_RESULT {m.type})")
                return
            cmd, p1, p2, p3, p4, x, y, z = items[m.seq]
            self.send(d.MAVLink_mission_item_int_message(
                1, 1, m.seq, d.MAV_FRAME_LOCAL_NED, cmd, 0, 1, p1, p2, p3, p4,
                int(round(x * 1e4)), int(round(y * 1e4)), z, d.MAV_MISSION_TYPE_MISSION))

    def set_param(self, name: str, value: float, timeout: float = 2.0) -> float:
        """PARAM_SET, then the PARAM_VALUE echo (a stale echo of a list in flight is skipped)."""
        self._inbox.clear()
        self.send(d.MAVLink_param_set_message(1, 1, name.encode(), float(value), d.MAV_PARAM_TYPE_REAL32))
        end = time.monotonic() + timeout
        got = None
        while time.monotonic() < end:
            try:
                got = self._wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name,
                                     max(end - time.monotonic(), 0.01), f"PARAM_VALUE for {name}")
            except LinkError:
                break
            if abs(got.param_value - value) <= 1e-6 * max(1.0, abs(value)):
                break
        if got is None:
            raise LinkError(f"no PARAM_VALUE for {name} from the autopilot within {timeout:.1f} s")
        return got.param_value

    def get_param(self, name: str, timeout: float = 0.5) -> float | None:
        """PARAM_REQUEST_READ by name: its value, or None if the autopilot has no such parameter
        (it does not answer for a name it does not know)."""
        self._inbox.clear()
        self.send(d.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
        try:
            return self._wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name,
                                  timeout, f"PARAM_VALUE for {name}").param_value
        except LinkError:
            return None

    def close(self) -> None:
        self.link.close()
