"""World loading: the shipped worlds, map_server conventions, and every bad input's one-line message."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from piano_sim.check import check_scenario, format_report, narrowest_passage
from piano_sim.collision import pose_is_free
from piano_sim.world import (
    SHIPPED_WORLDS,
    ObjectSpec,
    WorldError,
    load,
    load_map,
    load_scenario,
    validate_scenario,
    worlds_dir,
)

SPEC = ObjectSpec()


# ---------------------------------------------------------------------------------------
# Helpers: small worlds written into tmp_path


def write_image(path: Path, pixels: np.ndarray) -> Path:
    """pixels[row, col] with row 0 = the image's top, as map_server reads it."""
    Image.fromarray(np.asarray(pixels, dtype=np.uint8), mode="L").save(path)
    return path


def write_map(directory: Path, image: str = "map.pgm", name: str = "map.yaml", **overrides) -> Path:
    fields = {"image": image, "resolution": 1.0, "origin": [0.0, 0.0, 0.0], "negate": 0,
              "occupied_thresh": 0.65, "free_thresh": 0.25, "mode": "trinary"}
    fields.update(overrides)
    fields = {k: v for k, v in fields.items() if v is not None}
    path = directory / name
    path.write_text(yaml.safe_dump(fields))
    return path


def boxed_pixels(size: int = 100, wall: int = 2) -> np.ndarray:
    """A free square with a solid border of `wall` cells (254 free, 0 occupied)."""
    pixels = np.full((size, size), 254, dtype=np.uint8)
    pixels[:wall, :] = pixels[-wall:, :] = 0
    pixels[:, :wall] = pixels[:, -wall:] = 0
    return pixels


def write_scenario(directory: Path, text: str | None = None, **fields) -> Path:
    """A scenario in a 100 x 100 boxed world (map written too unless fields['map'] says otherwise)."""
    if not (directory / "map.pgm").exists():
        write_image(directory / "map.pgm", boxed_pixels())
        write_map(directory)
    path = directory / "scenario.yaml"
    if text is not None:
        path.write_text(text)
        return path
    data = {"map": "map.yaml", "start": {"x": 50.0, "y": 30.0, "theta": 0.0},
            "goal": {"x": 50.0, "y": 75.0, "half_size": 10.0}}
    for key, value in fields.items():
        if value is None:
            data.pop(key, None)
        else:
            data[key] = value
    path.write_text(yaml.safe_dump(data))
    return path


def error_of(call, *args) -> WorldError:
    with pytest.raises(WorldError) as info:
        call(*args)
    return info.value


def assert_names(error: WorldError, path: Path, field: str | None) -> str:
    message = str(error)
    assert "\n" not in message
    assert message.startswith(str(path) + ":"), message
    if field is not None:
        assert error.field == field
        assert f": {field}: " in message, message
    return message


def load_and_validate(path: Path):
    scenario = load_scenario(path)
    validate_scenario(scenario)
    return scenario


# ---------------------------------------------------------------------------------------
# The shipped worlds


@pytest.fixture(scope="module", params=SHIPPED_WORLDS)
def shipped(request):
    return load(request.param)


def test_shipped_worlds_exist_with_their_maps():
    directory = worlds_dir()
    for name in SHIPPED_WORLDS:
        assert (directory / f"{name}.yaml").is_file()
        map_yaml = yaml.safe_load((directory / "maps" / f"{name}.yaml").read_text())
        assert map_yaml == {"image": f"{name}.pgm", "resolution": 1.0, "origin": [0.0, 0.0, 0.0],
                            "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.25, "mode": "trinary"}
        with Image.open(directory / "maps" / f"{name}.pgm") as image:
            assert image.format == "PPM" and image.mode == "L"
            assert set(np.unique(np.asarray(image)).tolist()) <= {0, 254}


def test_shipped_world_loads_and_validates(shipped):
    assert shipped.name in SHIPPED_WORLDS
    assert shipped.object == SPEC
    world = shipped.map
    assert world.resolution == 1.0 and (world.origin_x, world.origin_y) == (0.0, 0.0)
    if shipped.name in ("mouse", "pteranodon", "rooms"):
        assert (world.width, world.height) == (800.0, 800.0)
    # a solid border wall, at least two cells thick
    occ = world.occupied
    assert occ[:2].all() and occ[-2:].all() and occ[:, :2].all() and occ[:, -2:].all()
    # every wall cell belongs to a 2 x 2 block of wall: no wall is thinner than two cells
    from scipy.ndimage import binary_opening

    assert np.array_equal(binary_opening(occ, structure=np.ones((2, 2)), border_value=1), occ)


def test_shipped_start_is_free(shipped):
    start = shipped.start
    assert pose_is_free(shipped.map, SPEC, start.x, start.y, start.theta)


def test_shipped_goal_inside_and_free(shipped):
    world, goal = shipped.map, shipped.goal
    x0, x1 = int(goal.x - goal.half_size), int(math.ceil(goal.x + goal.half_size))
    y0, y1 = int(goal.y - goal.half_size), int(math.ceil(goal.y + goal.half_size))
    assert 0 <= x0 and x1 <= world.cols and 0 <= y0 and y1 <= world.rows
    assert not world.occupied[y0:y1, x0:x1].any()
    assert not goal.contains(shipped.start.x, shipped.start.y)


def test_shipped_narrowest_passage_needs_rotation(shipped):
    report = check_scenario(shipped)
    assert report.ok, format_report(report)
    assert SPEC.width < report.narrowest_passage < SPEC.length
    assert report.needs_rotation is True
    assert 0.5 < report.free_fraction < 1.0


def test_specific_world_layouts():
    assert load("open").map.width <= 400  # a small world for quick tests
    rooms, room = load("rooms"), load("room")
    assert rooms.start.x < 400 and rooms.start.y < 400  # start bottom left
    assert rooms.goal.x < 400 and rooms.goal.y > 400  # goal top left
    # the room of `room` is a room of `rooms`: the same free cells inside [4, 396)^2
    assert np.array_equal(room.map.occupied[4:396, 4:396], rooms.map.occupied[4:396, 4:396])
    assert load("mouse").goal.x > 600 and load("mouse").goal.y > 600  # goal top right
    assert load("pteranodon").goal.x < 200 and load("pteranodon").goal.y > 600  # goal top left


# ---------------------------------------------------------------------------------------
# map_server conventions


def test_pgm_map_flips_rows_so_row_0_is_lowest_y(tmp_path):
    pixels = np.full((10, 20), 254, dtype=np.uint8)
    pixels[0, 0] = 0  # image top-left: the world's top-left cell
    pixels[9, 19] = 0  # image bottom-right: the world's bottom-right cell, y in [0, 1)
    write_image(tmp_path / "map.pgm", pixels)
    world = load_map(write_map(tmp_path, resolution=0.5))
    assert world.occupied.shape == (10, 20)
    assert (world.width, world.height) == (10.0, 5.0)
    assert world.occupied[9, 0] and world.occupied[0, 19]
    assert world.occupied.sum() == 2


def test_png_map_loads_like_the_pgm(tmp_path):
    pixels = boxed_pixels(30)
    pixels[10:15, 5:8] = 0
    write_image(tmp_path / "map.pgm", pixels)
    Image.fromarray(pixels, mode="L").convert("RGB").save(tmp_path / "map.png")
    from_pgm = load_map(write_map(tmp_path))
    from_png = load_map(write_map(tmp_path, image="map.png", name="png.yaml"))
    assert np.array_equal(from_pgm.occupied, from_png.occupied)
    assert from_png.occupied[30 - 1 - 12, 6] and not from_png.occupied[15, 15]


def test_negate_inverts_the_colours(tmp_path):
    pixels = np.full((4, 4), 254, dtype=np.uint8)
    pixels[1, 1] = 0
    write_image(tmp_path / "map.pgm", pixels)
    plain = load_map(write_map(tmp_path))
    negated = load_map(write_map(tmp_path, name="neg.yaml", negate=1))
    assert plain.occupied.sum() == 1 and plain.occupied[2, 1]
    assert np.array_equal(negated.occupied, ~plain.occupied)


def test_colour_image_uses_the_mean_of_the_channels_as_map_server(tmp_path):
    # (255, 255, 0): mean 170 -> p = 0.333, between the thresholds -> unknown -> obstacle;
    # a weighted luminance (226) would give p = 0.11 -> free.
    rgb = np.full((4, 4, 3), 254, dtype=np.uint8)
    rgb[1, 1] = (255, 255, 0)
    Image.fromarray(rgb, mode="RGB").save(tmp_path / "map.png")
    world = load_map(write_map(tmp_path, image="map.png"))
    assert world.occupied.sum() == 1 and world.occupied[2, 1]
    assert world.occupancy_values()[2, 1] == -1


def test_thresholds_make_grey_unknown_and_unknown_is_an_obstacle(tmp_path):
    # p = (255 - v) / 255: 250 -> 0.02 free, 128 -> 0.50 between (unknown), 40 -> 0.84 occupied
    pixels = np.array([[250, 128, 40]], dtype=np.uint8)
    write_image(tmp_path / "map.pgm", pixels)
    world = load_map(write_map(tmp_path))
    assert world.occupancy_values().tolist() == [[0, -1, 100]]
    assert world.occupied.tolist() == [[False, True, True]]
    # moving the thresholds changes the verdict on the same grey
    lenient = load_map(write_map(tmp_path, name="lenient.yaml", free_thresh=0.55, occupied_thresh=0.9))
    assert lenient.occupancy_values().tolist() == [[0, 0, -1]]


def test_origin_offset_is_applied(tmp_path):
    write_image(tmp_path / "map.pgm", boxed_pixels(100))
    world = load_map(write_map(tmp_path, origin=[-50.0, 200.0, 0.0]))
    assert (world.origin_x, world.origin_y) == (-50.0, 200.0)
    assert world.contains(0.0, 250.0) and not world.contains(60.0, 250.0)
    assert pose_is_free(world, SPEC, 0.0, 250.0, 0.0)
    assert not pose_is_free(world, SPEC, 50.0, 50.0, 0.0)  # the unshifted centre is off the map
    assert not pose_is_free(world, SPEC, 0.0, 205.0, 0.0)  # against the (shifted) bottom wall


# ---------------------------------------------------------------------------------------
# Bad input: one line naming the file and the field


def test_missing_scenario_file(tmp_path):
    path = tmp_path / "nope.yaml"
    message = assert_names(error_of(load_scenario, path), path, None)
    assert "not found" in message


def test_missing_map_file(tmp_path):
    path = write_scenario(tmp_path, map="missing.yaml")
    message = assert_names(error_of(load_scenario, path), path, "map")
    assert "missing.yaml" in message and "not found" in message


def test_unreadable_file(tmp_path):
    path = tmp_path / "binary.yaml"
    path.write_bytes(b"\xff\xfe\x00start: \x80\x81")
    assert_names(error_of(load_scenario, path), path, None)
    directory = tmp_path / "dir.yaml"
    directory.mkdir()
    assert "directory" in assert_names(error_of(load_scenario, directory), directory, None)


def test_broken_yaml(tmp_path):
    path = write_scenario(tmp_path, text="map: map.yaml\nstart: {x: 1, y: [2\n")
    message = assert_names(error_of(load_scenario, path), path, None)
    assert "broken YAML" in message and "line" in message


def test_yaml_that_is_not_a_mapping(tmp_path):
    path = write_scenario(tmp_path, text="- just\n- a list\n")
    assert "mapping" in assert_names(error_of(load_scenario, path), path, None)


@pytest.mark.parametrize("field", ["map", "start", "goal"])
def test_missing_top_level_field(tmp_path, field):
    path = write_scenario(tmp_path, **{field: None})
    assert "missing" in assert_names(error_of(load_scenario, path), path, field)


@pytest.mark.parametrize("field", ["start.x", "start.y", "goal.x", "goal.y"])
def test_missing_nested_field(tmp_path, field):
    top, key = field.split(".")
    value = {"start": {"x": 50.0, "y": 30.0}, "goal": {"x": 50.0, "y": 75.0}}[top]
    del value[key]
    path = write_scenario(tmp_path, **{top: value})
    assert "missing" in assert_names(error_of(load_scenario, path), path, field)


@pytest.mark.parametrize("field, bad", [("start.x", "fifty"), ("start.theta", "up"), ("goal.y", "top"),
                                        ("goal.half_size", "big"), ("object.length", "long")])
def test_mistyped_field(tmp_path, field, bad):
    top, key = field.split(".")
    value = {"start": {"x": 50.0, "y": 30.0, "theta": 0.0}, "goal": {"x": 50.0, "y": 75.0},
             "object": {"length": 40.0}}[top]
    value[key] = bad
    path = write_scenario(tmp_path, **{top: value})
    message = assert_names(error_of(load_scenario, path), path, field)
    assert "expected a number" in message and repr(bad) in message


def test_start_that_is_not_a_mapping(tmp_path):
    path = write_scenario(tmp_path, start=[50, 30])
    assert "expected a mapping" in assert_names(error_of(load_scenario, path), path, "start")


@pytest.mark.parametrize("field, value", [("image", None), ("resolution", None), ("origin", None),
                                          ("resolution", "one"), ("origin", [0, 0]), ("negate", 2),
                                          ("negate", True), ("mode", "colour")])
def test_bad_map_field(tmp_path, field, value):
    write_image(tmp_path / "map.pgm", boxed_pixels())
    path = write_map(tmp_path, **{field: value}) if value is not None else None
    if value is None:
        path = write_map(tmp_path)
        data = yaml.safe_load(path.read_text())
        del data[field]
        path.write_text(yaml.safe_dump(data))
    assert_names(error_of(load_map, path), path, field)
    # and through a scenario, the message names the map file, not the scenario
    scenario = write_scenario(tmp_path)
    assert_names(error_of(load_scenario, scenario), path, field)


def test_image_that_is_not_an_image(tmp_path):
    (tmp_path / "map.pgm").write_text("this is not a picture\n")
    path = write_map(tmp_path)
    message = assert_names(error_of(load_map, path), path, "image")
    assert "not a readable image" in message


def test_missing_image(tmp_path):
    path = write_map(tmp_path, image="gone.pgm")
    assert "not found" in assert_names(error_of(load_map, path), path, "image")


def test_start_in_collision(tmp_path):
    path = write_scenario(tmp_path, start={"x": 15.0, "y": 30.0, "theta": 0.0})  # overlaps the left wall
    message = assert_names(error_of(load_and_validate, path), path, "start")
    assert "overlaps" in message
    report = check_scenario(load_scenario(path))  # reported, not raised
    assert not report.start_valid and not report.ok and "overlaps" in format_report(report)


def test_start_outside_the_map(tmp_path):
    path = write_scenario(tmp_path, start={"x": 150.0, "y": 30.0})
    assert "outside the map" in assert_names(error_of(load_and_validate, path), path, "start")


def test_goal_outside_the_map(tmp_path):
    path = write_scenario(tmp_path, goal={"x": 50.0, "y": -40.0})
    assert "outside the map" in assert_names(error_of(load_and_validate, path), path, "goal")
    report = check_scenario(load_scenario(path))
    assert not report.goal_valid and report.narrowest_passage is None and not report.ok


def test_object_larger_than_the_map(tmp_path):
    path = write_scenario(tmp_path, object={"length": 300.0, "width": 150.0})
    assert "larger than the map" in assert_names(error_of(load_and_validate, path), path, "object")


def test_object_larger_than_the_free_space(tmp_path):
    # fits the 100 x 100 map but not its 96 x 96 free inside: every start pose collides
    path = write_scenario(tmp_path, object={"length": 98.0, "width": 60.0})
    assert_names(error_of(load_and_validate, path), path, "start")


def test_unknown_field_is_named(tmp_path):
    path = write_scenario(tmp_path, stat={"x": 1})
    assert "unknown field" in assert_names(error_of(load_scenario, path), path, "stat")


def test_shipped_world_name_resolves_and_unknown_name_fails():
    assert load("open").name == "open"
    message = str(error_of(load, "no_such_world"))
    assert message.startswith("no_such_world:") and "not a shipped world" in message


# ---------------------------------------------------------------------------------------
# The check report


def gap_world(gap: int, wall: int = 4, size: int = 120) -> np.ndarray:
    """Clearance-ready free grid: a horizontal wall across the middle with one gap `gap` cells wide."""
    occ = np.zeros((size, size), dtype=bool)
    occ[[0, -1], :] = occ[:, [0, -1]] = True
    occ[size // 2:size // 2 + wall, :] = True
    occ[size // 2:size // 2 + wall, 40:40 + gap] = False
    return occ


@pytest.mark.parametrize("gap, width", [(30, 30.0), (24, 24.0), (31, 32.0)])
def test_narrowest_passage_is_the_bottleneck_width(gap, width):
    from scipy.ndimage import distance_transform_edt

    clearance = distance_transform_edt(~gap_world(gap))
    assert narrowest_passage(clearance, (20, 60), (100, 60)) == width
    # two cells on the same side of the wall see the room (limited by their own clearance 30)
    assert narrowest_passage(clearance, (30, 30), (30, 80)) == 60.0


def test_narrowest_passage_none_when_disconnected():
    from scipy.ndimage import distance_transform_edt

    clearance = distance_transform_edt(~gap_world(0))
    assert narrowest_passage(clearance, (20, 60), (100, 60)) is None


def test_check_report_of_a_small_world(tmp_path):
    pixels = boxed_pixels(100)
    pixels[48:52, 2:98] = 0  # a wall across (image rows 48..51 = y in [48, 52))
    pixels[48:52, 60:94] = 254  # gap 34 wide
    write_image(tmp_path / "map.pgm", pixels)
    write_map(tmp_path)
    path = write_scenario(tmp_path, start={"x": 30.0, "y": 20.0, "theta": 0.0},
                          goal={"x": 30.0, "y": 80.0, "half_size": 10.0})
    report = check_scenario(path)
    assert (report.width, report.height, report.cols, report.rows) == (100.0, 100.0, 100, 100)
    free = 96 * 96 - 4 * (96 - 34)
    assert report.free_fraction == pytest.approx(free / 100 ** 2)
    assert report.start_valid and report.goal_valid and report.ok
    assert report.narrowest_passage == 34.0 and report.needs_rotation
    text = format_report(report)
    assert "100 x 100" in text and "narrowest passage start -> goal: 34" in text and "result: ok" in text
    # a gap narrower than the object's width: no route for it
    pixels[48:52, 60:94] = 0
    pixels[48:52, 60:78] = 254
    write_image(tmp_path / "map.pgm", pixels)
    narrow = check_scenario(path)
    assert narrow.narrowest_passage == 18.0 and not narrow.ok and "not wider" in narrow.route_problem
