"""Worlds: ROS map_server maps, and scenario files that name a map and a task.

A map is a map_server map YAML (image, resolution, origin, negate, occupied_thresh,
free_thresh, mode) with a PGM or PNG image (any image Pillow reads), read the way nav2's
map_server reads it (load_map, occupancy_from_gray; docs/worlds.md), so any map made for nav2
loads here, in its own units (metres) and origin. A scenario
YAML names the map (relative to the scenario file), the start pose, the goal square and
optionally the object's size and the model's lengths (piano_sim.lengths: scaled from the object
unless given). Every problem is reported as a WorldError whose message is one
line naming the file and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from PIL import Image, UnidentifiedImageError

from .geometry import ObjectSpec, OccupancyMap
from .lengths import SCENARIO_KEYS, refusal, resolve_lengths

MAP_MODES = ("trinary", "scale", "raw")


class WorldError(ValueError):
    """A world or scenario file that cannot be used; str() is one line naming file and field."""

    def __init__(self, path: str | Path, field_name: str | None, reason: str):
        self.path = str(path)
        self.field = field_name
        self.reason = reason
        where = f"{self.path}: {field_name}" if field_name else self.path
        super().__init__(f"{where}: {reason}")


@dataclass(frozen=True)
class Pose2D:
    x: float
    y: float
    theta: float = 0.0


@dataclass(frozen=True)
class Goal:
    x: float
    y: float
    half_size: float

    def contains(self, x: float, y: float) -> bool:
        return abs(x - self.x) <= self.half_size and abs(y - self.y) <= self.half_size


@dataclass(frozen=True)
class Scenario:
    name: str
    path: str
    map_path: str
    map: OccupancyMap
    start: Pose2D
    goal: Goal
    object: ObjectSpec = ObjectSpec()
    # the lengths the file sets (world units; goal_half_size when goal.half_size is given), as (name, value)
    # pairs; piano_sim.lengths.scenario_lengths resolves the others from the object
    lengths_given: tuple[tuple[str, float], ...] = ()
    units: str = "units"  # what a world unit is called on axes and in reports ("m" for a map in metres)


LENGTH_FIELDS = {**{name: f"lengths.{name}" for name in SCENARIO_KEYS}, "goal_half_size": "goal.half_size"}


# ---------------------------------------------------------------------------------------
# Reading helpers: every failure names the file and the field.


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise WorldError(path, None, "file not found") from None
    except IsADirectoryError:
        raise WorldError(path, None, "is a directory, not a YAML file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise WorldError(path, None, f"cannot read: {exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise WorldError(path, None, f"broken YAML{where}: {problem}") from None
    if not isinstance(data, dict):
        raise WorldError(path, None, "expected a YAML mapping of fields")
    return data


def _number(path: Path, data: dict[str, Any], key: str, *, default: float | None = None,
            prefix: str = "") -> float:
    name = prefix + key
    if key not in data:
        if default is None:
            raise WorldError(path, name, "missing")
        return float(default)
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise WorldError(path, name, f"expected a number, got {value!r}")
    if not math.isfinite(value):
        raise WorldError(path, name, f"must be finite, got {value!r}")
    return float(value)


def _mapping(path: Path, data: dict[str, Any], key: str, *, required: bool = True) -> dict[str, Any]:
    if key not in data:
        if required:
            raise WorldError(path, key, "missing")
        return {}
    value = data[key]
    if not isinstance(value, dict):
        raise WorldError(path, key, f"expected a mapping like {{x: ..., y: ...}}, got {value!r}")
    return value


# ---------------------------------------------------------------------------------------
# Maps


def load_map(path: str | Path) -> OccupancyMap:
    """Load a map_server map YAML and its image as nav2's map_server (Jazzy) reads them.

    Required like nav2: image, resolution, origin, negate, occupied_thresh, free_thresh; mode is
    optional (trinary). Refused where nav2 would load something the object cannot use: a rotated
    origin (nav2's costmaps ignore the yaw), thresholds out of order (0 <= free < occupied <= 1).
    """
    path = Path(path)
    data = _read_yaml(path)
    image_name = data.get("image")
    if image_name is None:
        raise WorldError(path, "image", "missing")
    if not isinstance(image_name, str) or not image_name:
        raise WorldError(path, "image", f"expected a file name, got {image_name!r}")
    resolution = _number(path, data, "resolution")
    if resolution <= 0:
        raise WorldError(path, "resolution", f"must be positive, got {resolution}")
    origin_x, origin_y = _origin(path, data)
    negate = _negate(path, data)
    free_thresh, occupied_thresh = _thresholds(path, data)
    mode = _mode(path, data)
    gray, alpha = _read_image(path, path.parent / image_name)  # an absolute image path stays as it is
    occupancy = occupancy_from_gray(gray, alpha, negate=negate, mode=mode,
                                    occupied_thresh=occupied_thresh, free_thresh=free_thresh)
    occupancy = np.ascontiguousarray(occupancy[::-1])  # image row 0 is the top: flip so row 0 = lowest y
    return OccupancyMap(occupied=np.ascontiguousarray(occupancy != 0), resolution=resolution,
                        origin_x=origin_x, origin_y=origin_y, source=str(path), occupancy=occupancy)


def _origin(path: Path, data: dict[str, Any]) -> tuple[float, float]:
    origin = data.get("origin")
    if origin is None:
        raise WorldError(path, "origin", "missing")
    if (not isinstance(origin, list) or len(origin) != 3
            or any(isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)
                   for v in origin)):
        raise WorldError(path, "origin", f"expected [x, y, yaw] (finite numbers), got {origin!r}")
    if origin[2] != 0:
        # map_server publishes the yaw, but nav2's costmaps and AMCL ignore it: no agreed meaning
        raise WorldError(path, "origin", f"a rotated map (yaw {origin[2]}) is not supported; use yaw 0")
    return float(origin[0]), float(origin[1])


def _negate(path: Path, data: dict[str, Any]) -> bool:
    if "negate" not in data:
        raise WorldError(path, "negate", "missing (0: black is occupied, 1: white is occupied)")
    negate = data["negate"]
    if isinstance(negate, float | bool) or negate not in (0, 1):
        raise WorldError(path, "negate", f"expected 0 or 1, got {negate!r}")
    return bool(negate)


def _thresholds(path: Path, data: dict[str, Any]) -> tuple[float, float]:
    free = _number(path, data, "free_thresh")
    occupied = _number(path, data, "occupied_thresh")
    if not 0.0 <= free:
        raise WorldError(path, "free_thresh", f"must be at least 0, got {free}")
    if not occupied <= 1.0:
        raise WorldError(path, "occupied_thresh", f"must be at most 1, got {occupied}")
    if not free < occupied:
        raise WorldError(path, "free_thresh",
                         f"need 0 <= free_thresh ({free}) < occupied_thresh ({occupied}) <= 1")
    return free, occupied


def _mode(path: Path, data: dict[str, Any]) -> str:
    mode = data.get("mode", "trinary")
    name = mode.lower() if isinstance(mode, str) else mode  # map_server takes any case
    if name not in MAP_MODES:
        raise WorldError(path, "mode", f"expected one of {', '.join(MAP_MODES)}, got {mode!r}")
    return name


def _read_image(map_path: Path, image_path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """The image as 8-bit grey levels (uint8, row 0 = top) and its alpha channel (None: opaque)."""
    try:
        with Image.open(image_path) as image:
            image.load()
            return _gray_and_alpha(image)
    except FileNotFoundError:
        raise WorldError(map_path, "image", f"image file {image_path} not found") from None
    except IsADirectoryError:
        raise WorldError(map_path, "image", f"{image_path} is a directory, not an image") from None
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise WorldError(map_path, "image", f"{image_path} is not a readable image ({exc})") from None


def _gray_and_alpha(image: Image.Image) -> tuple[np.ndarray, np.ndarray | None]:
    if image.mode in ("I", "I;16", "I;16B", "I;16L", "I;16N"):
        # 16-bit grey (PGM with maxval > 255, 16-bit PNG): to 8 bits as map_server's 8-bit read does
        wide = np.asarray(image, dtype=np.float64)
        return np.clip(np.floor(wide / 257.0 + 0.5), 0, 255).astype(np.uint8), None
    if image.mode == "F":
        raise ValueError("floating-point pixels; save the map as 8- or 16-bit grey")
    has_alpha = image.mode in ("LA", "La", "RGBA", "RGBa", "PA") or "transparency" in image.info
    if image.mode in ("1", "L") and not has_alpha:
        return np.asarray(image.convert("L"), dtype=np.uint8), None
    rgba = np.asarray(image.convert("RGBA"), dtype=np.float64)
    # a colour pixel's grey is the mean of R, G and B (test_worlds fixes this rule; see docs/worlds.md)
    gray = np.floor(rgba[..., :3].mean(axis=2) + 0.5).astype(np.uint8)
    return gray, (rgba[..., 3].astype(np.uint8) if has_alpha else None)


def occupancy_from_gray(gray: np.ndarray, alpha: np.ndarray | None, *, negate: bool, mode: str,
                        occupied_thresh: float, free_thresh: float) -> np.ndarray:
    """OccupancyGrid values (int8: 0 free, 100 occupied, -1 unknown) of 8-bit grey pixels, as nav2.

    nav2's map_server (Jazzy) computes in float32: p = 1 - v / 255 (v / 255 with negate); p >=
    occupied_thresh -> 100, then p <= free_thresh -> 0, else -1 (trinary) or, in scale mode,
    round(100 (p - free) / (occupied - free)); a pixel with alpha < 255 is -1 in both modes.
    Raw mode takes v itself when 0 <= v <= 100, else -1 (negate and alpha not used).
    """
    gray = np.asarray(gray, dtype=np.uint8)
    if mode == "raw":
        return np.where(gray <= 100, gray, -1).astype(np.int8)
    f32 = np.float32
    p = gray.astype(f32) / f32(255.0)
    if not negate:
        p = f32(1.0) - p
    out = np.full(gray.shape, -1, dtype=np.int8)
    out[p >= f32(occupied_thresh)] = 100
    out[p <= f32(free_thresh)] = 0
    if mode == "scale":
        between = (p > f32(free_thresh)) & (p < f32(occupied_thresh))
        scaled = (p - f32(free_thresh)) / f32(occupied_thresh - free_thresh) * f32(100.0)
        low = np.floor(scaled)
        rounded = np.where(scaled - low >= f32(0.5), low + f32(1.0), low)  # std::round (all >= 0 here)
        out[between] = rounded[between].astype(np.int8)
    if alpha is not None:
        out[np.asarray(alpha) < 255] = -1
    return out


# ---------------------------------------------------------------------------------------
# Scenarios


def load_scenario(path: str | Path) -> Scenario:
    """Load a scenario YAML and its map. Format problems raise WorldError; see validate_scenario."""
    path = Path(path)
    data = _read_yaml(path)
    map_name = data.get("map")
    if map_name is None:
        raise WorldError(path, "map", "missing")
    if not isinstance(map_name, str) or not map_name:
        raise WorldError(path, "map", f"expected a map YAML file name, got {map_name!r}")
    map_path = path.parent / map_name
    if not map_path.exists():
        raise WorldError(path, "map", f"map file {map_path} not found")
    occupancy_map = load_map(map_path)

    start_data = _mapping(path, data, "start")
    start = Pose2D(_number(path, start_data, "x", prefix="start."),
                   _number(path, start_data, "y", prefix="start."),
                   _number(path, start_data, "theta", default=0.0, prefix="start."))
    spec = _object(path, data)
    goal_data = _mapping(path, data, "goal")
    given = _given_lengths(path, data, goal_data)
    lengths = resolve_lengths(spec, given)
    _refuse_lengths(path, lengths, spec, occupancy_map)
    goal = Goal(_number(path, goal_data, "x", prefix="goal."),
                _number(path, goal_data, "y", prefix="goal."),
                lengths.values.goal_half_size)
    known = {"map", "start", "goal", "object", "lengths", "units", "name", "description"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise WorldError(path, unknown[0], f"unknown field (known: {', '.join(sorted(known))})")
    units = data.get("units", "units")
    if not isinstance(units, str) or not units.strip() or len(units) > 16:
        raise WorldError(path, "units", f"expected a short name of the world unit (such as m), got {units!r}")
    name = data.get("name") or path.stem
    return Scenario(name=str(name), path=str(path), map_path=str(map_path), map=occupancy_map,
                    start=start, goal=goal, object=spec, lengths_given=tuple(given.items()),
                    units=units.strip())


def _object(path: Path, data: dict[str, Any]) -> ObjectSpec:
    object_data = _mapping(path, data, "object", required=False)
    spec = ObjectSpec(_number(path, object_data, "length", default=40.0, prefix="object."),
                      _number(path, object_data, "width", default=20.0, prefix="object."),
                      _number(path, object_data, "mass", default=1.0, prefix="object."))
    for key in ("length", "width", "mass"):
        if getattr(spec, key) <= 0:
            raise WorldError(path, f"object.{key}", f"must be positive, got {getattr(spec, key)}")
    if spec.width > spec.length:
        raise WorldError(path, "object.width", f"the width ({spec.width}) must not exceed the length "
                         f"({spec.length}): length is the long side 2a")
    return spec


def _given_lengths(path: Path, data: dict[str, Any], goal_data: dict[str, Any]) -> dict[str, float]:
    """The lengths the file sets, each a positive number; an unknown key of `lengths:` is refused."""
    lengths_data = _mapping(path, data, "lengths", required=False)
    unknown = sorted(set(lengths_data) - set(SCENARIO_KEYS))
    if unknown:
        raise WorldError(path, f"lengths.{unknown[0]}", f"unknown length (known: {', '.join(SCENARIO_KEYS)}; "
                         "the goal's size is goal.half_size)")
    given = {key: _number(path, lengths_data, key, prefix="lengths.") for key in SCENARIO_KEYS
             if key in lengths_data}
    if "half_size" in goal_data:
        given["goal_half_size"] = _number(path, goal_data, "half_size", prefix="goal.")
    for key, value in given.items():
        if value <= 0:
            raise WorldError(path, LENGTH_FIELDS[key], f"must be positive, got {value}")
    return given


def _refuse_lengths(path: Path, lengths, spec: ObjectSpec, world: OccupancyMap) -> None:
    """A combination of lengths that cannot work (piano_sim.lengths.refusal), as a WorldError. An object
    too large for its map is left to validate_scenario: that reason comes before its lengths'."""
    if _too_large(spec, world):
        return
    refused = refusal(lengths, spec, (world.width, world.height))
    if refused is not None:
        name, reason = refused
        where = "given" if lengths.given(name) else f"scaled from the object x {lengths.factor:g}"
        raise WorldError(path, LENGTH_FIELDS[name], f"{reason} ({name} {where})")


def _too_large(spec: ObjectSpec, world: OccupancyMap) -> bool:
    return spec.width >= min(world.width, world.height) or spec.length >= max(world.width, world.height)


def validate_scenario(scenario: Scenario) -> None:
    """Geometric checks: start inside the map and free, goal inside the map, object fits."""
    from .collision import pose_is_free  # local import: collision compiles kernels (it imports geometry)

    world = scenario.map
    path = scenario.path
    spec = scenario.object
    if _too_large(spec, world):
        raise WorldError(path, "object", f"the object ({spec.length} x {spec.width}) is larger than the "
                         f"map ({world.width:g} x {world.height:g})")
    start = scenario.start
    if not world.contains(start.x, start.y):
        raise WorldError(path, "start", f"({start.x:g}, {start.y:g}) is outside the map "
                         f"[{world.origin_x:g}, {world.origin_x + world.width:g}] x "
                         f"[{world.origin_y:g}, {world.origin_y + world.height:g}]")
    if not pose_is_free(world, spec, start.x, start.y, start.theta):
        raise WorldError(path, "start", f"the object at ({start.x:g}, {start.y:g}, theta {start.theta:g}) "
                         "overlaps an obstacle or the map edge")
    goal = scenario.goal
    if not world.contains(goal.x, goal.y):
        raise WorldError(path, "goal", f"({goal.x:g}, {goal.y:g}) is outside the map")


SHIPPED_WORLDS = ("open", "room", "mouse", "pteranodon", "rooms")


def worlds_dir() -> Path:
    """The shipped worlds: from the installed share/ when built, else from the source tree."""
    source = Path(__file__).resolve().parents[1] / "worlds"
    if source.is_dir():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("piano_sim")) / "worlds"
    except Exception:  # noqa: BLE001 - no ament index: fall back to the source layout
        return source


def resolve_scenario(name_or_path: str | Path) -> Path:
    """A path to a scenario YAML, or the name of a shipped world ('mouse')."""
    candidate = Path(name_or_path)
    if candidate.suffix in (".yaml", ".yml") or candidate.exists():
        return candidate
    shipped = worlds_dir() / f"{name_or_path}.yaml"
    if shipped.exists():
        return shipped
    raise WorldError(name_or_path, None, f"no such scenario file, and not a shipped world "
                     f"({', '.join(SHIPPED_WORLDS)})")


def load(name_or_path: str | Path) -> Scenario:
    """Resolve, load and validate a scenario: what every command does with its SCENARIO argument."""
    scenario = load_scenario(resolve_scenario(name_or_path))
    validate_scenario(scenario)
    return scenario
