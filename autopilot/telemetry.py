"""What the GCS link streams, built from the autopilot's newest state: the messages QGC, MAVSDK
and MAVProxy show for a PX4 vehicle, and the battery model behind SYS_STATUS / BATTERY_STATUS.

The "GPS" is the estimator stream's position (the vehicle sends no GNSS message): GPS_RAW_INT is
a 3D fix at that position while the estimate is valid, no fix otherwise. SYS_STATUS 3D_MAG is the
vehicle's magnetometer in HIL_SENSOR: present when it arrives, healthy when finite and of
plausible norm (`hil.mag_health`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

from landing_contract.airframe import NOMINAL
from landing_contract.geo import to_geodetic
from landing_contract.hil import flip, flip_q
from landing_contract.mavlink import incline_landing as d

from . import safety
from .hil import mag_health

# message -> default interval [s] of simulation time
STREAMS = {
    "ATTITUDE": 0.02, "LOCAL_POSITION_NED": 0.02, "GLOBAL_POSITION_INT": 0.1,
    "EXTENDED_SYS_STATE": 0.2, "SYS_STATUS": 1.0, "HOME_POSITION": 2.0,
    "ATTITUDE_QUATERNION": 0.1, "GPS_RAW_INT": 0.2, "VFR_HUD": 0.25, "BATTERY_STATUS": 1.0,
    "ALTITUDE": 0.1, "SYSTEM_TIME": 1.0, "SERVO_OUTPUT_RAW": 0.1, "ESTIMATOR_STATUS": 0.5,
    "MISSION_CURRENT": 1.0,
}
#: also answered on MAV_CMD_REQUEST_MESSAGE, not streamed
ON_REQUEST = ("AUTOPILOT_VERSION", "HEARTBEAT", "PROTOCOL_VERSION")
MSG_IDS = {name: getattr(d, f"MAVLINK_MSG_ID_{name}") for name in (*STREAMS, *ON_REQUEST)}
NAMES = {v: k for k, v in MSG_IDS.items()}

SENSORS = {   # SYS_STATUS bit -> what makes it healthy
    d.MAV_SYS_STATUS_SENSOR_3D_GYRO: "imu", d.MAV_SYS_STATUS_SENSOR_3D_ACCEL: "imu",
    d.MAV_SYS_STATUS_SENSOR_3D_MAG: "mag", d.MAV_SYS_STATUS_SENSOR_GPS: "estimate",
    d.MAV_SYS_STATUS_AHRS: "estimate", d.MAV_SYS_STATUS_SENSOR_BATTERY: "battery",
    d.MAV_SYS_STATUS_PREARM_CHECK: "prearm", d.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS: "armed",
    d.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL: "armed",
    d.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION: "armed",
    d.MAV_SYS_STATUS_SENSOR_YAW_POSITION: "armed", d.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL: "armed",
    d.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL: "armed",
}


@dataclass
class Battery:
    """A LiPo pack drained by the rotors' shaft power τ Ω = k_τ Ω³ (Eq. 2's torque law) over a
    motor and ESC efficiency: open-circuit voltage linear in the state of charge, an internal
    resistance, current from P = (V_oc - R I) I."""
    cells: int = 3
    capacity_ah: float = 2.2
    r_int: float = 0.03               # [Ω] pack
    efficiency: float = 0.7           # shaft power / electrical power
    v_empty: float = 3.5              # [V/cell] at 0 % charge
    v_full: float = 4.2               # [V/cell] at 100 %
    soc: float = 1.0
    current: float = 0.0              # [A]
    consumed_ah: float = 0.0
    energy_j: float = 0.0

    def v_oc(self) -> float:
        return self.cells * (self.v_empty + (self.v_full - self.v_empty) * self.soc)

    @property
    def voltage(self) -> float:
        return self.v_oc() - self.r_int * self.current

    def step(self, thrust: list[float], dt: float) -> None:
        p_shaft = 0.0
        for f in thrust:
            if f >= 0.0:
                w = math.sqrt(f / NOMINAL.k_b)
                p_shaft += NOMINAL.k_tau * w ** 3
            else:
                w = math.sqrt(-f / NOMINAL.k_b_rev)
                p_shaft += NOMINAL.k_tau_rev * w ** 3
        p = p_shaft / self.efficiency
        v = self.v_oc()
        disc = v * v - 4.0 * self.r_int * p
        self.current = (v - math.sqrt(max(disc, 0.0))) / (2.0 * self.r_int)
        self.consumed_ah += self.current * dt / 3600.0
        self.energy_j += p * dt
        self.soc = max(0.0, 1.0 - self.consumed_ah / self.capacity_ah)


def euler_frd(q_flu_world) -> tuple[float, float, float]:
    """Roll, pitch, yaw (NED/FRD convention, as ATTITUDE wants) from a z-up/FLU quaternion."""
    w, x, y, z = flip_q(q_flu_world)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


class Telemetry:
    def __init__(self, link) -> None:
        self.link = link                  # the GcsLink: state, modes, heartbeat
        self.battery = Battery()
        self._t_batt: float | None = None

    def step(self, t: float) -> None:
        """Once a cycle: the battery drains with the rotors' commands."""
        st = self.link.state
        if self._t_batt is not None and t > self._t_batt and st.get("armed"):
            self.battery.step(st.get("thrust", (0.0,) * 4), min(t - self._t_batt, 0.02))
        elif not st.get("armed"):
            self.battery.current = 0.0
        self._t_batt = t

    def health(self) -> dict:
        st, s = self.link.state, self.link.modes.s
        est = safety.estimate_valid(st)[0]
        imu = bool(st) and all(math.isfinite(float(c)) for c in (*st.get("accel", ()), *st.get("gyro", ())))
        mag_present, mag = mag_health(st.get("mag"))
        return {"imu": imu, "estimate": est, "battery": self.battery.soc > 0.15,
                "prearm": s.armed or safety.prearm(st)[0], "armed": s.armed, "mag": mag,
                "mag_present": mag_present}

    def sys_status_bits(self) -> tuple[int, int, int]:
        h = self.health()
        present = 0
        for bit, what in SENSORS.items():
            if what != "mag" or h["mag_present"]:
                present |= bit
        enabled = healthy = 0
        for bit, what in SENSORS.items():
            if (what != "armed" or h["armed"]) and present & bit:
                enabled |= bit
            if h[what] and enabled & bit:
                healthy |= bit
        return present, enabled, healthy

    def build(self, name: str):
        link = self.link
        st, modes = link.state, link.modes
        s = modes.s
        if name == "HEARTBEAT":
            return link.heartbeat()
        if name == "AUTOPILOT_VERSION":
            from .px4 import autopilot_version
            return autopilot_version()
        if name == "PROTOCOL_VERSION":
            from .px4 import protocol_version
            return protocol_version()
        if name == "SYS_STATUS":
            present, enabled, healthy = self.sys_status_bits()
            b = self.battery
            return d.MAVLink_sys_status_message(present, enabled, healthy, int(st.get("load", 0) * 10),
                                                int(b.voltage * 1000), int(b.current * 100),
                                                int(round(b.soc * 100)), 0, 0, 0, 0, 0, 0)
        if name == "EXTENDED_SYS_STATE":
            return d.MAVLink_extended_sys_state_message(d.MAV_VTOL_STATE_MC, s.landed_state)
        if name == "BATTERY_STATUS":
            b = self.battery
            cell = int(b.voltage / b.cells * 1000)
            return d.MAVLink_battery_status_message(
                0, d.MAV_BATTERY_FUNCTION_ALL, d.MAV_BATTERY_TYPE_LIPO, 32767,
                [cell] * b.cells + [65535] * (10 - b.cells), int(b.current * 100),
                int(b.consumed_ah * 1000), int(b.energy_j / 100), int(round(b.soc * 100)),
                int(b.soc * b.capacity_ah / b.current * 3600) if b.current > 0.1 else 0,
                d.MAV_BATTERY_CHARGE_STATE_OK if b.soc > 0.15 else d.MAV_BATTERY_CHARGE_STATE_LOW,
                [0] * 4, 0, 0)
        if name == "MISSION_CURRENT":
            n = len(s.mission)
            state = (d.MISSION_STATE_NO_MISSION if n == 0 else d.MISSION_STATE_COMPLETE if s.current >= n
                     else d.MISSION_STATE_ACTIVE if s.mode == "AUTO.MISSION" else d.MISSION_STATE_NOT_STARTED)
            return d.MAVLink_mission_current_message(min(s.current, max(n - 1, 0)), n, state,
                                                     int(s.mode == "AUTO.MISSION"))
        if name == "HOME_POSITION":
            lat, lon, alt = to_geodetic(modes.home)
            hn = flip(modes.home)
            return d.MAVLink_home_position_message(lat, lon, alt, *hn, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        if not st:
            return None
        t = st["t"]
        ms = int(t * 1000) & 0xFFFFFFFF
        us = int(t * 1e6)
        if name == "SYSTEM_TIME":
            return d.MAVLink_system_time_message(int(time.time() * 1e6), ms)
        if name == "ATTITUDE":
            r, p, y = euler_frd(st["q"])
            w = flip(st["w"])
            return d.MAVLink_attitude_message(ms, r, p, y, w[0], w[1], w[2])
        if name == "ATTITUDE_QUATERNION":
            w = flip(st["w"])
            return d.MAVLink_attitude_quaternion_message(ms, *flip_q(st["q"]), w[0], w[1], w[2], [0.0] * 4)
        if name == "LOCAL_POSITION_NED":
            pn, vn = flip(st["p"]), flip(st["v"])
            return d.MAVLink_local_position_ned_message(ms, *pn, *vn)
        lat, lon, alt = to_geodetic(st["p"])
        vn = flip(st["v"])
        hdg = math.degrees(euler_frd(st["q"])[2]) % 360
        rel = float(st["p"][2]) - float(modes.home[2])
        ground = math.hypot(vn[0], vn[1])
        if name == "GLOBAL_POSITION_INT":
            return d.MAVLink_global_position_int_message(ms, lat, lon, alt, int(round(rel * 1000)),
                                                         *(int(round(x * 100)) for x in vn), int(round(hdg * 100)))
        if name == "GPS_RAW_INT":
            fix = d.GPS_FIX_TYPE_3D_FIX if safety.estimate_valid(st)[0] else d.GPS_FIX_TYPE_NO_FIX
            cog = int(round(math.degrees(math.atan2(vn[1], vn[0])) % 360 * 100)) if ground > 0.1 else 65535
            return d.MAVLink_gps_raw_int_message(us, fix, lat, lon, alt, 80, 120, int(round(ground * 100)),
                                                 cog, 12, alt, 500, 800, 200, 0, 0)
        if name == "VFR_HUD":
            u = st.get("u", (0.0,) * 4)
            throttle = int(round(100 * sum(abs(c) for c in u) / 4))
            return d.MAVLink_vfr_hud_message(ground, ground, int(round(hdg)) % 360, throttle,
                                             alt / 1000.0, float(st["v"][2]))
        if name == "ALTITUDE":
            amsl = alt / 1000.0
            # local: above the world's origin; terrain unknown (NaN) and no clearance measured
            # (negative), as common.xml says for a vehicle without terrain data or range finder
            return d.MAVLink_altitude_message(us, amsl, amsl, float(st["p"][2]), rel, math.nan, -1.0)
        if name == "SERVO_OUTPUT_RAW":
            # bidirectional ESCs: 1500 µs is a stopped rotor, 1000 / 2000 full reverse / forward
            u = st.get("u", (0.0,) * 4)
            pwm = [int(round(1500 + 500 * c)) for c in u] + [0] * 12
            return d.MAVLink_servo_output_raw_message(us & 0xFFFFFFFF, 0, *pwm)
        if name == "ESTIMATOR_STATUS":
            ok = safety.estimate_valid(st)[0]
            flags = (d.ESTIMATOR_ATTITUDE | d.ESTIMATOR_VELOCITY_HORIZ | d.ESTIMATOR_VELOCITY_VERT
                     | d.ESTIMATOR_POS_HORIZ_REL | d.ESTIMATOR_POS_HORIZ_ABS | d.ESTIMATOR_POS_VERT_ABS
                     | d.ESTIMATOR_PRED_POS_HORIZ_REL | d.ESTIMATOR_PRED_POS_HORIZ_ABS) if ok else 0
            return d.MAVLink_estimator_status_message(us, flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0, 0.5, 0.8)
        return None
