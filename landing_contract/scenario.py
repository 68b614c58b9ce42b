"""Scenario files (TOML): one flight, validated before anything flies.

A bad file gets one sentence naming the file, the key and what was expected. The same
structure is what `gcs land` builds from its command-line flags, what the vehicle receives in
its `reset` query and what the recorder stores in the log's metadata.

    [world]      incline_deg, friction ("high" | "low"), platform_size [m, m], platform_height
    [mission]    approach ("vertical" | "normal"), impact_speed [m/s], altitude, gate_height
    [controller] variant, params (table of name = value)
    [link]       esc_delay_ms, esc_jitter_ms (uniform extra delay per command), actuator_loss
                 (probability a command is lost; the ESC holds the last one),
                 actuator_duplication (probability a command arrives twice, the copy with its
                 own jitter); sensor_delay_ms, sensor_jitter_ms, sensor_loss,
                 sensor_duplication: the same on the sensor path (sitl/link.py)
    [episode]    horizon_s, settle_speed, settle_rate, settle_hold_s, max_flight_s, max_range_m
    [plant]      airframe overrides (table), perturb (bool), effects (table of name = bool),
                 com_offset [x, y, z] (fixes the CoM offset instead of drawing it),
                 params.<effect> tables of parameter overrides (esc, aero, lugre, imu, ...)
    seed         integer, the source of every random draw of the flight
    clock        "lockstep" | "realtime"
"""
from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Any

from . import controllers

# section -> key -> (type or tuple of allowed values, default)
SCHEMA: dict[str, dict[str, tuple[Any, Any]]] = {
    "world": {
        "incline_deg": (float, 10.0),
        "friction": (("high", "low"), "high"),
        "platform_size": (list, [3.0, 3.0]),
        # height of the platform's centre above the ground [m]; by default (None) the platform
        # stands with its lowest edge PLATFORM_CLEARANCE above the ground at every incline
        "platform_height": (float, None),
        "platform_x": (float, 4.0),          # platform centre, world x (north) [m]
    },
    "mission": {
        "approach": (("vertical", "normal"), "vertical"),
        "impact_speed": (float, 1.0),
        "altitude": (float, 3.0),            # cruise altitude above the ground [m]
        "gate_height": (float, 1.0),         # start of the final descent above the touchdown point [m]
        "hold_s": (float, 0.0),              # hover above the platform this long before the approach [s]
    },
    "controller": {
        "variant": (str, "proposed"),
        "params": (dict, {}),
    },
    "link": {
        "esc_delay_ms": (float, 2.0),
        "esc_jitter_ms": (float, 0.0),
        "actuator_loss": (float, 0.0),
        "actuator_duplication": (float, 0.0),
        "sensor_delay_ms": (float, 0.0),     # on top of the IMU's own 2 ms (sitl/sensors.py)
        "sensor_jitter_ms": (float, 0.0),
        "sensor_loss": (float, 0.0),
        "sensor_duplication": (float, 0.0),
    },
    "episode": {
        "horizon_s": (float, 30.0),          # §3.1.1: stabilise within 30 s after impact
        "settle_speed": (float, 0.02),       # [m/s] below this ...
        "settle_rate": (float, 0.05),        # [rad/s] ... and this ...
        "settle_hold_s": (float, 2.0),       # ... for this long counts as stabilised
        "max_flight_s": (float, 120.0),      # give up if no touchdown by then
        "max_range_m": (float, 50.0),        # ... or once this far from the start (flyaway)
    },
    "plant": {
        "airframe": (dict, {}),
        "perturb": (bool, True),             # §3.1.1: every flight draws its own plant
        "effects": (dict, {}),               # PLANT_EFFECTS overrides
        "com_offset": (list, []),            # [x, y, z] true CoM offset [m]: overrides the draw
        "params": (dict, {}),                # per-effect parameter overrides (sitl/plant.py)
    },
}
# the vehicle's physics effects (sitl/plant.py), each switchable for plant ablations
PLANT_EFFECTS: dict[str, bool] = {
    "perturbation": True, "esc": True, "bemt": True, "flapping": True, "drag": True,
    "gyroscopic": True, "ground_effect": True, "lugre": True, "imu": True,
    "estimator_noise": True, "compliant_contact": False,
}
TOP: dict[str, tuple[Any, Any]] = {"seed": (int, 0), "clock": (("lockstep", "realtime"), "lockstep"),
                                    "name": (str, "")}


class ScenarioError(ValueError):
    pass


PLATFORM_THICKNESS = 0.10    # [m] the platform box's thickness
PLATFORM_CLEARANCE = 0.30    # [m] default height of the platform's lowest edge above the ground


def platform_rise(world: dict) -> float:
    """How far the tilted platform box reaches above (and below) its centre [m]: half its
    length along the slope times sin α plus half its thickness times cos α. Takes a scenario's
    [world] or the vehicle's world description (both have incline_deg, platform_size)."""
    a = math.radians(world["incline_deg"])
    return world["platform_size"][0] / 2 * math.sin(a) + PLATFORM_THICKNESS / 2 * math.cos(a)


def platform_center_height(world: dict) -> float:
    """Height of the platform's centre [m]: `world.platform_height`, or by default the height
    that keeps the tilted platform's lowest edge PLATFORM_CLEARANCE above the ground (at least
    0.5 m). A fixed height would sink the downhill part of a steep platform into the ground, so
    that a short slide would touch the ground, a failure, long before the edge is reached."""
    if world.get("platform_height") is not None:
        return float(world["platform_height"])
    return max(0.5, platform_rise(world) + PLATFORM_CLEARANCE)


def defaults() -> dict:
    d: dict[str, Any] = {k: copy.deepcopy(v[1]) for k, v in TOP.items()}
    for sec, keys in SCHEMA.items():
        d[sec] = {k: copy.deepcopy(v[1]) for k, v in keys.items()}
    return d


def _check(where: str, key: str, value: Any, spec: Any, default: Any = 0) -> Any:
    if value is None and default is None:
        return None                      # "not set": a default derived at use (platform_height)
    if isinstance(spec, tuple):
        if value not in spec:
            raise ScenarioError(f"{where}: key '{key}' must be one of {', '.join(map(repr, spec))},"
                                f" not {value!r}")
        return value
    if spec is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if spec is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if isinstance(value, spec) and not (spec is int and isinstance(value, bool)):
        return value
    raise ScenarioError(f"{where}: key '{key}' must be a {spec.__name__}, not {value!r}")


def _merge_tables(base: dict, over: dict) -> dict:
    """`over` merged key by key onto a copy of `base`, nested tables recursively."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = (_merge_tables(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict)
                  else copy.deepcopy(v))
    return out


merge_tables = _merge_tables


def merge(base: dict, overrides: dict, where: str = "scenario") -> dict:
    """Validated deep merge of `overrides` onto `base`. Tables (controller.params,
    plant.params.<effect>, ...) merge key by key, so that a campaign axis
    "controller.params.X" or a `--param` flag adds to the scenario's own parameters instead of
    replacing them."""
    out = copy.deepcopy(base)
    for k, v in overrides.items():
        if k in TOP:
            out[k] = _check(where, k, v, *TOP[k])
        elif k in SCHEMA:
            if not isinstance(v, dict):
                raise ScenarioError(f"{where}: [{k}] must be a table")
            for kk, vv in v.items():
                if kk not in SCHEMA[k]:
                    raise ScenarioError(f"{where}: unknown key '{k}.{kk}'; expected one of"
                                        f" {', '.join(SCHEMA[k])}")
                vv = _check(where, f"{k}.{kk}", vv, *SCHEMA[k][kk])
                if isinstance(vv, dict) and isinstance(out[k][kk], dict):
                    vv = _merge_tables(out[k][kk], vv)     # tables add to the base's
                out[k][kk] = vv
        elif k == "campaign":
            out[k] = copy.deepcopy(v)     # expanded by the campaign runner
        else:
            raise ScenarioError(f"{where}: unknown key '{k}'; expected one of"
                                f" {', '.join([*TOP, *SCHEMA])}")
    validate(out, where)
    return out


# key -> (low, high, what): the range of each scalar key not checked further below; bounds
# are inclusive, a None bound is open
RANGES: dict[str, tuple[float | None, float | None, str]] = {
    "world.platform_height": (0.0, 100.0, "m"),
    "world.platform_x": (-1000.0, 1000.0, "m"),
    "mission.altitude": (0.0, 1000.0, "m"),
    "mission.gate_height": (0.0, 100.0, "m"),
    "mission.hold_s": (0.0, 3600.0, "s"),
    "episode.horizon_s": (0.001, 3600.0, "s"),
    "episode.settle_speed": (0.0, 100.0, "m/s"),
    "episode.settle_rate": (0.0, 100.0, "rad/s"),
    "episode.settle_hold_s": (0.0, 3600.0, "s"),
    "episode.max_flight_s": (0.001, 86400.0, "s"),
    "episode.max_range_m": (0.001, 1.0e5, "m"),
    "seed": (0, 2 ** 63 - 1, ""),
}


def _numbers(node: Any, key: str):
    """(dotted key, value) of every number in a scenario tree, lists by index."""
    if isinstance(node, bool):
        return
    if isinstance(node, (int, float)):
        yield key, node
    elif isinstance(node, dict):
        for k, v in node.items():
            yield from _numbers(v, f"{key}.{k}" if key else str(k))
    elif isinstance(node, (list, tuple)):
        for i, v in enumerate(node):
            yield from _numbers(v, f"{key}[{i}]")


def _get(s: dict, dotted: str) -> Any:
    node: Any = s
    for part in dotted.split("."):
        node = node[part]
    return node


def validate_controller(s: dict, where: str = "scenario") -> None:
    """The controller's name and every parameter against the declared table
    (landing_contract/controllers.py)."""
    c = s["controller"]
    if c["variant"] not in controllers.VARIANTS:
        raise ScenarioError(f"{where}: 'controller.variant' must be one of"
                            f" {', '.join(controllers.variant_names())}, not {c['variant']!r}")
    for name, value in c["params"].items():
        why = controllers.check_param(c["variant"], name, value)
        if why:
            raise ScenarioError(f"{where}: 'controller.params.{name}': {why}")


def validate(s: dict, where: str = "scenario") -> None:
    """The whole scenario: every number finite, every key in its range, the controller and its
    parameters as declared; one sentence naming `where` and the key otherwise."""
    for key, value in _numbers({k: v for k, v in s.items() if k != "campaign"}, ""):
        if isinstance(value, float) and not math.isfinite(value):
            raise ScenarioError(f"{where}: key '{key}' must be a finite number, not {value}")
    for key, (lo, hi, unit) in RANGES.items():
        v = _get(s, key)
        if v is not None and not ((lo is None or v >= lo) and (hi is None or v <= hi)):
            raise ScenarioError(f"{where}: key '{key}' must be in [{lo:g}, {hi:g}]"
                                f"{' ' + unit if unit else ''}, not {v}")
    validate_controller(s, where)
    w, m = s["world"], s["mission"]
    co = s["plant"]["com_offset"]
    if co and (len(co) != 3 or not all(isinstance(c, (int, float)) and abs(c) < 0.2 for c in co)):
        raise ScenarioError(f"{where}: 'plant.com_offset' must be three numbers within ±0.2 m")
    for name, value in s["plant"]["effects"].items():
        if name not in PLANT_EFFECTS:
            raise ScenarioError(f"{where}: unknown key 'plant.effects.{name}'; expected one of"
                                f" {', '.join(PLANT_EFFECTS)}")
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: key 'plant.effects.{name}' must be true or false")
    if not 0.0 <= w["incline_deg"] < 80.0:
        raise ScenarioError(f"{where}: 'world.incline_deg' must be in [0, 80), not {w['incline_deg']}")
    if len(w["platform_size"]) != 2 or min(w["platform_size"]) <= 0.6:
        raise ScenarioError(f"{where}: 'world.platform_size' must be two lengths > 0.6 m")
    if not 0.0 < m["impact_speed"] <= 10.0:
        raise ScenarioError(f"{where}: 'mission.impact_speed' must be in (0, 10] m/s")
    ln = s["link"]
    for key in ("esc_delay_ms", "esc_jitter_ms", "sensor_delay_ms", "sensor_jitter_ms"):
        if not 0.0 <= ln[key] <= 100.0:
            raise ScenarioError(f"{where}: 'link.{key}' must be in [0, 100] ms, not {ln[key]}")
    for key in ("actuator_loss", "sensor_loss", "actuator_duplication", "sensor_duplication"):
        if not 0.0 <= ln[key] < 1.0:
            raise ScenarioError(f"{where}: 'link.{key}' must be a probability in [0, 1),"
                                f" not {ln[key]}")
    if not s["episode"]["max_range_m"] > 0.0:
        raise ScenarioError(f"{where}: 'episode.max_range_m' must be a distance > 0 m")


def load(path: str | Path) -> dict:
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: not valid TOML ({e})") from None
    return merge(defaults(), raw, str(path))
