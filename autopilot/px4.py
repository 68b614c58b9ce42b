"""How the autopilot presents itself as PX4: its custom-mode encoding, the modes it flies, the
AUTOPILOT_VERSION and PROTOCOL_VERSION it reports.

PX4's custom_mode (px4_custom_mode.h) is main_mode << 16 | sub_mode << 24; DO_SET_MODE carries
the same two numbers as param2 (main) and param3 (sub), SET_MODE the packed word. QGC, MAVSDK
and MAVProxy pick PX4's mode names from HEARTBEAT.autopilot = MAV_AUTOPILOT_PX4.
"""
from __future__ import annotations

import hashlib
from importlib.metadata import PackageNotFoundError, version as _dist_version
from pathlib import Path

from landing_contract.mavlink import incline_landing as d

MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
        "STABILIZED": 7}
AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}

#: the modes this autopilot flies (a multicopter without RC: no MANUAL, ALTCTL, ACRO,
#: STABILIZED); OFFBOARD on SET_POSITION_TARGET_LOCAL_NED (autopilot/offboard.py)
FLOWN = ("POSCTL", "AUTO.TAKEOFF", "AUTO.LOITER", "AUTO.MISSION", "AUTO.LAND", "AUTO.RTL", "OFFBOARD")

#: what the link serves, and nothing it does not (no SET_ATTITUDE_TARGET, no
#: SET_POSITION_TARGET_GLOBAL_INT, no FTP, no fence: fence uploads are refused)
CAPABILITIES = (d.MAV_PROTOCOL_CAPABILITY_MISSION_INT | d.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | d.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | d.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | d.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
                | d.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)

FLIGHT_SW = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF    # PX4 1.15.0, release (FIRMWARE_VERSION_TYPE 255)
VENDOR_ID, PRODUCT_ID = 0, 0
UID = 0x494E434C494E45         # "INCLINE": this stack's board id


def encode(name: str) -> int:
    """'AUTO.LOITER' -> PX4 custom_mode."""
    main, _, sub = name.partition(".")
    return (MAIN[main] << 16) | ((AUTO_SUB[sub] if sub else 0) << 24)


def decode(main: int, sub: int) -> str | None:
    """PX4 main and sub mode -> name, or None if there is no such PX4 mode. POSCTL's sub modes
    (orbit, slow) are POSCTL; AUTO without a known sub mode is no mode."""
    names = {v: k for k, v in MAIN.items()}
    name = names.get(int(main))
    if name is None:
        return None
    if name != "AUTO":
        return name
    subs = {v: k for k, v in AUTO_SUB.items()}
    return f"AUTO.{subs[int(sub)]}" if int(sub) in subs else None


def decode_custom(custom_mode: int) -> str | None:
    return decode((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


def autopilot_version() -> d.MAVLink_autopilot_version_message:
    return d.MAVLink_autopilot_version_message(
        CAPABILITIES, FLIGHT_SW, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, VENDOR_ID, PRODUCT_ID, UID,
        [0] * 18)


def _hash8(data: bytes) -> list[int]:
    return list(hashlib.sha256(data).digest()[:8])


def _library() -> bytes:
    try:
        return f"pymavlink {_dist_version('pymavlink')}".encode()
    except PackageNotFoundError:               # pragma: no cover - pymavlink is a dependency
        return b"pymavlink"


# PROTOCOL_VERSION's two 8-byte hashes. MAVLink asks for git hashes of the spec and of the
# library; this stack has neither git checkout at run time, so they are the first 8 bytes of
# the SHA-256 of the project's dialect XML (incline_landing.xml, which includes pymavlink's
# common.xml) and of "pymavlink <version>" (the library that generated and parses the dialect).
SPEC_HASH = _hash8((Path(d.__file__).with_name("incline_landing.xml")).read_bytes())
LIBRARY_HASH = _hash8(_library())


def protocol_version() -> d.MAVLink_protocol_version_message:
    """MAVLink 2 only (version 200), MAVLink 1 understood (min 100): the answer to 519."""
    return d.MAVLink_protocol_version_message(200, 100, 200, SPEC_HASH, LIBRARY_HASH)
