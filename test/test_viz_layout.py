"""The shipped Foxglove layout (src/piano_recorder/foxglove/piano.json), as Lichtblick 1.10 / Foxglove
read it: panel titles from `foxglovePanelTitle` (every plot has one, all different), the 3D panel's
camera target from `cameraState.targetOffset` (the centre of the main job's world, room: 400 x 520), and
only topics (and message fields) the graph publishes (piano_contract.names)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from piano_contract import names

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "src" / "piano_recorder" / "foxglove" / "piano.json"
WORLDS = ROOT / "src" / "piano_sim" / "worlds"


@pytest.fixture(scope="module")
def layout() -> dict:
    return json.loads(LAYOUT.read_text())


def _kind(panel_id: str) -> str:
    return panel_id.split("!", 1)[0]


def _graph_topics() -> set[str]:
    """Every topic some node of the graph publishes, as names.py spells them."""
    topics = {value for key, value in vars(names).items() if key.endswith("_TOPIC")}
    return topics | {names.proposal_topic(i) for i in range(4)}


def _message_paths(layout: dict) -> list[str]:
    """Every topic or message path (`/topic.field...`) a panel of the layout names."""
    paths = []
    for panel_id, config in layout["configById"].items():
        kind = _kind(panel_id)
        if kind == "3D":
            paths += list(config["topics"])
        elif kind == "Plot":
            paths += [p["value"] for p in config["paths"]]
            if config.get("xAxisVal") == "custom":
                paths.append(config["xAxisPath"]["value"])
        elif kind == "RawMessages":
            paths.append(config["topicPath"])
    return paths


def _map_extent(world: str) -> tuple[float, float, float, float]:
    """(origin x, origin y, width, height) of a shipped world's map, from its map_server files."""
    info = yaml.safe_load((WORLDS / "maps" / f"{world}.yaml").read_text())
    header = (WORLDS / "maps" / info["image"]).read_bytes()[:32].split()
    assert header[0] == b"P5"
    cols, rows = int(header[1]), int(header[2])
    resolution = float(info["resolution"])
    return float(info["origin"][0]), float(info["origin"][1]), cols * resolution, rows * resolution


def test_every_panel_is_in_the_layout_tree_and_every_plot_has_a_title(layout):
    panels = layout["configById"]

    def leaves(node):
        return [node] if isinstance(node, str) else [*leaves(node["first"]), *leaves(node["second"])]

    assert sorted(leaves(layout["layout"])) == sorted(panels)
    assert {"3D", "Plot", "RawMessages"} <= {_kind(p) for p in panels}
    plots = {p: c for p, c in panels.items() if _kind(p) == "Plot"}
    titles = [c.get("foxglovePanelTitle") for c in plots.values()]
    assert all(isinstance(t, str) and t.strip() for t in titles), titles
    assert len(set(titles)) == len(titles)  # not all "Plot"
    assert all("title" not in c for c in plots.values())  # the key this viewer ignores


def test_the_3d_camera_looks_at_the_default_worlds_centre(layout):
    (three,) = [c for p, c in layout["configById"].items() if _kind(p) == "3D"]
    assert three["followTf"] == names.MAP_FRAME and three["followMode"] == "follow-none"
    camera = three["cameraState"]
    x0, y0, width, height = _map_extent("room")  # the world of the main job (scripts/main.sh)
    assert camera["targetOffset"] == [x0 + width / 2, y0 + height / 2, 0] == [200, 260, 0]
    assert camera["target"] == [0, 0, 0]  # not added to it a second time by a viewer that reads both
    assert camera["distance"] > max(width, height)  # the whole world in view, from above
    assert (camera["perspective"], camera["phi"]) == (False, 0)


def test_the_layout_names_only_topics_and_fields_the_graph_publishes(layout):
    from piano_interfaces.msg import EpisodeStats, Observation

    published = _graph_topics()
    types = {names.EPISODE_STATS_TOPIC: EpisodeStats, names.OBSERVATION_TOPIC: Observation}
    paths = _message_paths(layout)
    topics = {p.split(".", 1)[0] for p in paths}
    assert topics <= published, topics - published
    assert {names.OBSERVATION_TOPIC, names.EPISODE_STATS_TOPIC, names.HEADING_TOPIC, names.FOOTPRINT_TOPIC,
            names.RAYS_TOPIC, names.PATH_TOPIC, names.GOAL_TOPIC, names.MAP_TOPIC} <= topics
    for path in paths:
        topic, _, field = path.partition(".")
        if field:  # a message path: its first field exists in the topic's type
            fields = types[topic].get_fields_and_field_types()
            assert field.split(".", 1)[0].split("[", 1)[0] in fields, path
    plotted = {p["value"] for c in layout["configById"].values() for p in c.get("paths", [])}
    assert {f"{names.EPISODE_STATS_TOPIC}.steps", f"{names.EPISODE_STATS_TOPIC}.collisions"} <= plotted


def test_the_installed_layout_is_the_source(layout):
    from piano_recorder.layout import shipped_layout

    assert shipped_layout() == layout


def test_a_runs_layout_looks_at_its_world(layout):
    """A world in metres with a negative origin (8 x 6 m from (-3, -2)): the camera on its centre, the
    whole world in view and inside the clipping planes; every other panel and key as shipped."""
    from piano_recorder.layout import layout_for_world

    own = layout_for_world(layout, -3.0, -2.0, 8.0, 6.0)
    camera = own["configById"]["3D!piano"]["cameraState"]
    assert camera["targetOffset"] == [1.0, 1.0, 0]
    assert 8.0 < camera["distance"] < 20.0 and camera["near"] < 0.1 * camera["distance"] < camera["far"]
    assert layout["configById"]["3D!piano"]["cameraState"]["targetOffset"] == [200, 260, 0]  # not changed
    shipped_800 = layout_for_world(layout, 0.0, 0.0, 800.0, 800.0)["configById"]["3D!piano"]["cameraState"]
    assert shipped_800["distance"] == layout["configById"]["3D!piano"]["cameraState"]["distance"]
    with pytest.raises(ValueError, match="no extent"):
        layout_for_world(layout, 0.0, 0.0, 0.0, 5.0)
    shipped = json.loads(LAYOUT.read_text())
    for part in (own, shipped):
        del part["configById"]["3D!piano"]["cameraState"]
    assert own == shipped


def test_a_runs_layout_draws_lines_for_its_object(layout):
    """Line widths and arrows in the paper's units (footprint 1.5, arrow 30) scale with the object: a
    1 m object (scale 1/40) gets a footprint line of 0.0375 m and an arrow of 0.75 m."""
    from piano_recorder.layout import layout_for_world

    topics = layout["configById"]["3D!piano"]["topics"]
    own = layout_for_world(layout, -3.0, -2.0, 8.0, 6.0, scale=1 / 40)["configById"]["3D!piano"]["topics"]
    assert own["/piano/footprint"]["lineWidth"] == pytest.approx(topics["/piano/footprint"]["lineWidth"] / 40)
    assert own["/piano/viz/path"]["lineWidth"] == pytest.approx(topics["/piano/viz/path"]["lineWidth"] / 40)
    assert own["/piano/viz/direction"]["arrowScale"] == pytest.approx(
        [s / 40 for s in topics["/piano/viz/direction"]["arrowScale"]])
    assert layout_for_world(layout, 0.0, 0.0, 400.0, 520.0)["configById"]["3D!piano"]["topics"] == topics
    with pytest.raises(ValueError, match="scale must be positive"):
        layout_for_world(layout, 0.0, 0.0, 1.0, 1.0, scale=0.0)
