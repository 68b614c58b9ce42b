"""A running stack, live in Foxglove: the Foxglove SDK's WebSocket server on
ws://127.0.0.1:8765+N (`sitl up` starts it), fed from the telemetry bus.

Channels: the scene, the vehicle's FrameTransform and the episode events in Foxglove's
well-known schemas (gcs/foxglove_scene.py, as the logs have them), and the plot channels
(vehicle/truth, vehicle/zmp, autopilot/control, autopilot/status) as JSON with the bus's
schemas, thinned to PLOT_HZ of simulation time. The static scene (ground, platform, vehicle) is
sent again every second so a panel opened late shows it. The server also listens on the GCS
link as one more ground station (a HEARTBEAT a second makes the autopilot send it its streams):
STATUSTEXT goes to the Log channel and the simulated GPS fix to a LocationFix channel.
"""
from __future__ import annotations

import json
import threading
import time

import foxglove
from foxglove.channels import FrameTransformChannel, LocationFixChannel, LogChannel, SceneUpdateChannel

from landing_contract import bus
from landing_contract.airframe import Airframe
from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import MavUdp, local
from landing_contract.ports import Ports

from . import foxglove_scene as fox

FOXGLOVE_PORT = 8765          # + N, Foxglove's default WebSocket port for instance 0
PLOT_HZ = 100.0
PLOTTED = ("vehicle/truth", "vehicle/zmp", "autopilot/control", "autopilot/status")


def port(instance: int) -> int:
    return FOXGLOVE_PORT + instance


def open_listener(ports: Ports):
    """A zenoh peer that only listens to the stack (it binds no bus port of its own, so a
    `gcs land --connect` recorder can still take the recorder's)."""
    return bus.open_client(ports, [ports.bus_endpoint(p) for p in (ports.bus_vehicle, ports.bus_autopilot)])


class LiveServer:
    def __init__(self, instance: int):
        self.instance = instance
        self.ctx = foxglove.Context()
        self.server = foxglove.start_server(name=f"incline-sitl {instance}", host="127.0.0.1",
                                            port=port(instance), context=self.ctx)
        top = f"/sitl/{instance}"
        self.scene = SceneUpdateChannel(f"{top}/scene", context=self.ctx)
        self.tf = FrameTransformChannel(f"{top}/vehicle/tf", context=self.ctx)
        self.log = LogChannel(f"{top}/log", context=self.ctx)
        self.gps = LocationFixChannel(f"{top}/gps", context=self.ctx)
        self.plots = {k: foxglove.Channel(f"{top}/{k}", message_encoding="json", context=self.ctx,
                                          schema=foxglove.Schema(name=bus.SCHEMAS[k]["title"], encoding="jsonschema",
                                                                 data=json.dumps(bus.SCHEMAS[k]).encode()))
                      for k in PLOTTED}
        self._next_plot = {k: 0.0 for k in PLOTTED}
        self._next_scene = 0.0
        self._world: dict | None = None
        self._airframe = Airframe()
        self._static: list = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.session = open_listener(Ports(instance))
        self._sub = bus.subscribe_all(self.session, instance, self._on_sample)
        self._beat = threading.Thread(target=self._republish, daemon=True)
        self._beat.start()
        self.mav = MavUdp.ephemeral(255, d.MAV_COMP_ID_UDP_BRIDGE)
        self._autopilot = local(Ports(instance).autopilot_gcs)
        self._gcs = threading.Thread(target=self._listen_gcs_link, daemon=True)
        self._gcs.start()

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.server.port}"

    def _republish(self) -> None:
        while not self._stop.wait(1.0):
            if self._world is None:
                self._ask_world()
            with self._lock:
                static = list(self._static)
            for u in static:
                self.scene.log(u)

    def _listen_gcs_link(self) -> None:
        """STATUSTEXT and GPS_RAW_INT from the autopilot, stamped with the newest bus time."""
        last_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_hb >= 1.0:
                last_hb = now
                self.mav.send([d.MAVLink_heartbeat_message(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID,
                                                           0, 0, 0, 3)], self._autopilot)
            try:
                self.mav.wait(0.2)
                got = self.mav.recv()
            except OSError:                       # closed under us: stopping
                return
            for m, _addr, _raw in got:
                kind = m.get_type()
                if kind == "STATUSTEXT":
                    t = self._t
                    self.log.log(fox.statustext_log(t, m.severity, m.text), log_time=int(t * 1e9))
                elif kind == "GPS_RAW_INT" and m.fix_type >= 2:
                    t = m.time_usec * 1e-6
                    self.gps.log(fox.location_fix(t, m), log_time=int(t * 1e9))

    _t = 0.0                                      # the newest simulation time on the bus

    def _ask_world(self) -> None:
        """Joined after the episode started: the vehicle's state query says what world it is."""
        try:
            for r in self.session.get(bus.control_key(self.instance, "state"), payload=b"{}", timeout=0.5):
                if r.ok is not None:
                    reply = json.loads(r.ok.payload.to_bytes())
                    if reply.get("ok") and "world" in reply:
                        self._on_episode({"event": "start", "t": reply.get("t", 0.0),
                                          "info": {"world": reply["world"]}})
                    return
        except Exception:               # the vehicle not up yet, or gone: asked again in 1 s
            return

    def _on_sample(self, suffix: str, payload: bytes) -> None:
        for raw in bus.split(payload):
            try:
                s = bus.decode(raw)
            except ValueError:
                continue
            t = float(s.get("t", 0.0))
            ns = int(round(t * 1e9))
            self._t = t
            if suffix == "vehicle/truth":
                self.tf.log(fox.frame_transform(s), log_time=ns)
            elif suffix == "vehicle/episode":
                self._on_episode(s)
                self.log.log(fox.episode_log(s), log_time=ns)
            if suffix == "vehicle/truth" and self._world is not None and (t >= self._next_scene or t < self._next_scene - 1.0):
                self._next_scene = t + fox.SCENE_PERIOD_S
                self.scene.log(fox.contact_scene(s, self._world, self._airframe), log_time=ns)
            if suffix in self.plots:
                nxt = self._next_plot[suffix]
                if t >= nxt or t < nxt - 1.0:             # thinned; a reset starts again at 0
                    self._next_plot[suffix] = t + 1.0 / PLOT_HZ
                    self.plots[suffix].log(raw, log_time=ns)

    def _on_episode(self, s: dict) -> None:
        if s.get("event") != "start":
            return
        info = s.get("info", {})
        try:
            af = Airframe().with_overrides(**info.get("scenario", {}).get("plant", {}).get("airframe", {}))
        except (TypeError, ValueError, AttributeError):
            af = Airframe()
        t = float(s.get("t", 0.0))
        with self._lock:
            self._world, self._airframe = info.get("world"), af
            self._static = [fox.vehicle_scene(af, t)] + ([fox.world_scene(self._world, t)] if self._world else [])
        self._next_scene = 0.0
        for u in self._static:
            self.scene.log(u)

    def close(self) -> None:
        self._stop.set()
        self._gcs.join(1.0)
        self.mav.close()
        try:
            self._sub.undeclare()
        except Exception:
            pass
        self.session.close()
        self.server.stop()

