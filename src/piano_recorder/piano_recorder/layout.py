"""The Foxglove layout of a recorded run: the shipped one (share/piano_recorder/foxglove/piano.json, the
source in src/piano_recorder/foxglove/), with its 3D panel's camera on the run's world.

The shipped layout looks at `room`, the main job's world (its centre (200, 260) from 1,100 units above),
and draws its lines and arrows in the paper's units (a footprint 1.5 wide, an arrow 30 long); a world
elsewhere (a map in metres, an origin far from 0) would be a dot at the edge of the view or out of it,
under lines wider than its object. The bringup writes this layout beside every recorded run
(`<output>/foxglove_layout.json`): the camera on the run's world, the lines scaled with its object.
Lichtblick 1.10 and Foxglove read the camera's target from `cameraState.targetOffset` (docs/recording.md).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

LAYOUT_FILE = "foxglove/piano.json"  # under the package's share folder
# The shipped camera sees an 800 x 800 world whole from 1,100 units: the distance over the world's larger
# side, and the clipping planes around it, scale with the world.
VIEW_OVER_SIDE = 1100.0 / 800.0
NEAR_OVER_DISTANCE = 0.5 / 1100.0
FAR_OVER_DISTANCE = 5000.0 / 1100.0


def shipped_layout() -> dict:
    """The layout as installed (the package's share folder)."""
    from ament_index_python.packages import get_package_share_directory

    return json.loads((Path(get_package_share_directory("piano_recorder")) / LAYOUT_FILE).read_text())


def layout_for_world(layout: dict, origin_x: float, origin_y: float, width: float, height: float,
                     scale: float = 1.0) -> dict:
    """A copy of `layout` whose 3D panels look down at the centre of the world [origin_x, origin_x +
    width] x [origin_y, origin_y + height] (world units: the map frame's), the whole world in view, with
    its topics' line widths and arrow sizes times `scale` (the object's length / 40:
    piano_sim.lengths.scale_factor)."""
    if not (width > 0 and height > 0):
        raise ValueError(f"a world of {width:g} x {height:g} has no extent to look at")
    if not scale > 0:
        raise ValueError(f"the lines' scale must be positive, got {scale:g}")
    out = copy.deepcopy(layout)
    distance = VIEW_OVER_SIDE * max(width, height)
    for panel_id, config in out["configById"].items():
        if panel_id.split("!", 1)[0] != "3D":
            continue
        camera = config["cameraState"]
        camera["targetOffset"] = [origin_x + width / 2.0, origin_y + height / 2.0, 0]
        camera["distance"] = distance
        camera["near"] = NEAR_OVER_DISTANCE * distance
        camera["far"] = FAR_OVER_DISTANCE * distance
        for settings in config.get("topics", {}).values():
            if "lineWidth" in settings:
                settings["lineWidth"] = settings["lineWidth"] * scale
            if "arrowScale" in settings:
                settings["arrowScale"] = [size * scale for size in settings["arrowScale"]]
    return out


def write_layout(path: str | Path, world, scale: float = 1.0, layout: dict | None = None) -> Path:
    """The layout (default: the shipped one) on `world` (an OccupancyMap: origin_x, origin_y, width,
    height), its lines times `scale`, written to path; returns the path."""
    path = Path(path)
    chosen = layout_for_world(layout if layout is not None else shipped_layout(), world.origin_x,
                              world.origin_y, world.width, world.height, scale)
    path.write_text(json.dumps(chosen, indent=2) + "\n")
    return path
