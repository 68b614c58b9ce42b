"""Local world frame <-> geodetic, flat earth about the stack's geodetic origin (PX4 SITL's
default home, where the world's origin is): what the autopilot reports in GLOBAL_POSITION_INT,
HOME_POSITION and GPS_RAW_INT, converts global-frame missions with, and what the recorder's
foxglove.LocationFix shows.
"""
from __future__ import annotations

import math

from .hil import flip

HOME_LAT, HOME_LON, HOME_ALT = 47.397742, 8.545594, 488.0    # PX4 SITL's default home
EARTH_R = 6378137.0                                           # WGS-84 equatorial radius [m]


def to_geodetic_deg(p_world) -> tuple[float, float, float]:
    """World (x north... as flip gives NED) [m] -> latitude, longitude [deg], altitude AMSL [m]."""
    n, e, dn = flip(p_world)
    lat = HOME_LAT + math.degrees(n / EARTH_R)
    lon = HOME_LON + math.degrees(e / (EARTH_R * math.cos(math.radians(HOME_LAT))))
    return lat, lon, HOME_ALT - dn


def to_geodetic(p_world) -> tuple[int, int, int]:
    """World -> lat/lon [1e-7 deg], alt [mm] AMSL, as MAVLink's *_INT messages carry them."""
    lat, lon, alt = to_geodetic_deg(p_world)
    return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000))


def to_local(lat: float, lon: float, alt_amsl: float) -> tuple[float, float, float]:
    """Latitude, longitude [deg], altitude AMSL [m] -> local NED [m] (to_geodetic_deg inverted)."""
    n = math.radians(lat - HOME_LAT) * EARTH_R
    e = math.radians(lon - HOME_LON) * EARTH_R * math.cos(math.radians(HOME_LAT))
    return n, e, HOME_ALT - alt_amsl
