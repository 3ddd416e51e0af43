"""Maps as nav2's map_server (Jazzy) reads them: resolution, origin, negate, mode, thresholds, alpha.

Every test writes its own small map (a few pixels, with Pillow) and compares what loads with
values worked out by hand from map_server's rule (docs/worlds.md, "Maps"):
p = 1 - v / 255 (v / 255 with negate: 1); p >= occupied_thresh -> 100, p <= free_thresh -> 0,
else -1 (trinary) or round(100 (p - free) / (occupied - free)) (scale); alpha < 255 -> -1;
raw: v when v <= 100, else -1. The image's top row is the map's highest y.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from piano_sim.check import check_scenario, format_report
from piano_sim.collision import points_blocked, pose_is_free
from piano_sim.world import ObjectSpec, WorldError, load, load_map, load_scenario

CENTRE = np.zeros((1, 2))  # one body point: the cell lookup the simulator makes


def write_map(directory: Path, pixels, *, image: str = "map.pgm", name: str = "map.yaml",
              mode_of_image: str | None = None, **fields) -> Path:
    """pixels[row, col] with row 0 the image's top; the YAML with nav2's required fields (None drops one)."""
    array = np.asarray(pixels, dtype=np.uint16 if mode_of_image == "I;16" else np.uint8)
    Image.fromarray(array).save(directory / image)
    data = {"image": image, "resolution": 1.0, "origin": [0.0, 0.0, 0.0], "negate": 0,
            "occupied_thresh": 0.65, "free_thresh": 0.25, "mode": "trinary", **fields}
    path = directory / name
    path.write_text(yaml.safe_dump({k: v for k, v in data.items() if v is not None}))
    return path


def blocked(world, x: float, y: float) -> bool:
    return bool(points_blocked(world.occupied, world.resolution, world.origin_x, world.origin_y, CENTRE,
                               x, y, 0.0))


def values(world) -> list[list[int]]:
    """OccupancyGrid values with the image's top row first (as the pixels were written)."""
    return world.occupancy_values()[::-1].tolist()


# ---------------------------------------------------------------------------------------
# Resolution and origin: where every cell is in the world


def test_resolution_005_negative_origin_places_every_cell(tmp_path):
    pixels = np.full((3, 4), 254)
    pixels[0, 0] = 0  # image top-left: cell ix 0, iy 2: x in [-1.00, -0.95), y in [-0.40, -0.35)
    pixels[2, 3] = 0  # image bottom-right: cell ix 3, iy 0: x in [-0.85, -0.80), y in [-0.50, -0.45)
    world = load_map(write_map(tmp_path, pixels, resolution=0.05, origin=[-1.0, -0.5, 0.0]))
    assert (world.cols, world.rows) == (4, 3)
    assert world.width == pytest.approx(0.2) and world.height == pytest.approx(0.15)
    assert world.occupied[2, 0] and world.occupied[0, 3] and world.occupied.sum() == 2
    assert blocked(world, -0.975, -0.375) and blocked(world, -0.825, -0.475)
    assert not blocked(world, -0.925, -0.375) and not blocked(world, -0.975, -0.425)
    assert not blocked(world, -0.825, -0.425) and not blocked(world, -0.875, -0.475)
    # the map covers x in [-1.0, -0.8), y in [-0.5, -0.35); outside it is blocked
    assert world.contains(-0.999, -0.499) and not world.contains(-0.79, -0.4)
    assert not world.contains(-0.9, -0.34) and blocked(world, -1.01, -0.4) and blocked(world, -0.9, -0.51)


def test_resolution_003_negative_origin_places_every_cell(tmp_path):
    pixels = np.full((2, 5), 254)
    pixels[0, 1] = 0  # cell ix 1, iy 1: x in [-0.27, -0.24), y in [-0.03, 0.00)
    pixels[1, 4] = 0  # cell ix 4, iy 0: x in [-0.18, -0.15), y in [-0.06, -0.03)
    world = load_map(write_map(tmp_path, pixels, resolution=0.03, origin=[-0.3, -0.06, 0.0]))
    assert (world.origin_x, world.origin_y, world.resolution) == (-0.3, -0.06, 0.03)
    assert world.width == pytest.approx(0.15) and world.height == pytest.approx(0.06)
    assert world.occupied.tolist() == [[False, False, False, False, True], [False, True, False, False, False]]
    assert blocked(world, -0.255, -0.015) and blocked(world, -0.165, -0.045)
    for x, y in [(-0.285, -0.015), (-0.225, -0.015), (-0.255, -0.045), (-0.195, -0.045), (-0.165, -0.015)]:
        assert not blocked(world, x, y), (x, y)


# ---------------------------------------------------------------------------------------
# negate and the three modes


def test_trinary_thresholds_count_equality_as_nav2(tmp_path):
    # p = 1 - v/255: 254 -> 0.004 free, 128 -> 0.498 unknown, 0 -> 1 occupied;
    # with occupied_thresh 0.6 and free_thresh 0.2: 102 -> p = 0.6 (= occupied_thresh: occupied),
    # 204 -> p = 0.2 (= free_thresh: free), 103 -> 0.596 and 203 -> 0.204 unknown
    world = load_map(write_map(tmp_path, [[254, 128, 0]]))
    assert values(world) == [[0, -1, 100]]
    edges = load_map(write_map(tmp_path, [[102, 103, 203, 204]], name="edges.yaml",
                               occupied_thresh=0.6, free_thresh=0.2))
    assert values(edges) == [[100, -1, -1, 0]]
    assert edges.occupied.tolist() == [[True, True, True, False]]
    assert edges.unknown_cells == 2


def test_negate_makes_white_occupied(tmp_path):
    # negate 1: p = v/255: 0 -> 0 free, 254 -> 0.996 occupied, 128 -> 0.502 unknown
    plain = load_map(write_map(tmp_path, [[0, 254, 128]]))
    negated = load_map(write_map(tmp_path, [[0, 254, 128]], name="neg.yaml", negate=1))
    assert values(plain) == [[100, 0, -1]]
    assert values(negated) == [[0, 100, -1]]


def test_scale_mode_grades_the_band_between_the_thresholds(tmp_path):
    # free 0.25, occupied 0.65: in between, round(100 (p - 0.25) / 0.4):
    # 178: p = 0.3020 -> 12.99 -> 13; 128: p = 0.4980 -> 62.01 -> 62; 100: p = 0.6078 -> 89.46 -> 89;
    # 191: p = 0.2510 -> 0.245 -> 0 (in the band, rounds to free); 255 -> 0; 89: p = 0.651 -> 100
    world = load_map(write_map(tmp_path, [[255, 191, 178, 128, 100, 89, 0]], mode="scale"))
    assert values(world) == [[0, 0, 13, 62, 89, 100, 100]]
    # the object moves only where the map says 0: every graded cell is an obstacle
    assert world.occupied.tolist() == [[False, False, True, True, True, True, True]]
    assert world.unknown_cells == 0
    negated = load_map(write_map(tmp_path, [[0, 77, 255]], name="neg.yaml", mode="scale", negate=1))
    assert values(negated) == [[0, 13, 100]]  # 77: p = 0.3020 as 178 above


def test_scale_and_trinary_make_transparent_pixels_unknown(tmp_path):
    # RGBA: an opaque white pixel is free; white or black with any transparency is unknown
    rgba = np.array([[[255, 255, 255, 255], [255, 255, 255, 0], [0, 0, 0, 128], [0, 0, 0, 255]]],
                    dtype=np.uint8)
    Image.fromarray(rgba).save(tmp_path / "map.png")
    for mode in ("scale", "trinary"):
        path = tmp_path / f"{mode}.yaml"
        path.write_text(yaml.safe_dump({"image": "map.png", "resolution": 0.05, "origin": [0, 0, 0],
                                        "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.25,
                                        "mode": mode}))
        world = load_map(path)
        assert values(world) == [[0, -1, -1, 100]], mode
        assert world.unknown_cells == 2
    # grey with alpha (LA) reads the same
    la = np.array([[[254, 255], [254, 0], [0, 100]]], dtype=np.uint8)
    Image.fromarray(la, mode="LA").save(tmp_path / "la.png")
    path = tmp_path / "la.yaml"
    path.write_text((tmp_path / "trinary.yaml").read_text().replace("map.png", "la.png"))
    assert values(load_map(path)) == [[0, -1, -1]]


def test_raw_mode_takes_the_value_itself(tmp_path):
    # raw: v in 0..100 is the cell's value, anything above is unknown; negate does not apply
    pixels = [[0, 1, 50, 100, 101, 200, 255]]
    expected = [[0, 1, 50, 100, -1, -1, -1]]
    world = load_map(write_map(tmp_path, pixels, mode="raw"))
    assert values(world) == expected
    assert values(load_map(write_map(tmp_path, pixels, name="neg.yaml", mode="raw", negate=1))) == expected
    assert world.occupied.tolist() == [[False, True, True, True, True, True, True]]
    assert world.unknown_cells == 3


def test_raw_mode_ignores_alpha(tmp_path):
    rgba = np.array([[[0, 0, 0, 0], [60, 60, 60, 100], [255, 255, 255, 255]]], dtype=np.uint8)
    Image.fromarray(rgba).save(tmp_path / "map.png")
    path = tmp_path / "map.yaml"
    path.write_text(yaml.safe_dump({"image": "map.png", "resolution": 1.0, "origin": [0, 0, 0], "negate": 0,
                                    "occupied_thresh": 0.65, "free_thresh": 0.25, "mode": "raw"}))
    assert values(load_map(path)) == [[0, 60, -1]]


def test_a_map_as_map_saver_writes_it(tmp_path):
    # map_saver (trinary): occupied 0, unknown 205, free 254, with 0.65 and 0.196 in the YAML;
    # 205: p = 50/255 = 0.19608 > 0.196 -> unknown
    world = load_map(write_map(tmp_path, [[0, 205, 254]], free_thresh=0.196, mode=None))
    assert values(world) == [[100, -1, 0]] and world.unknown_cells == 1


def test_mode_is_case_insensitive_and_defaults_to_trinary(tmp_path):
    pixels = [[254, 128, 0]]
    assert values(load_map(write_map(tmp_path, pixels, mode=None))) == [[0, -1, 100]]
    assert values(load_map(write_map(tmp_path, pixels, name="s.yaml", mode="Scale"))) == [[0, 62, 100]]


def test_sixteen_bit_grey_reads_as_eight_bits(tmp_path):
    # 16-bit v -> round(v / 257): 65535 -> 255 free, 32896 -> 128 unknown, 0 -> 0 occupied
    for image in ("map.png", "map.pgm"):
        world = load_map(write_map(tmp_path, [[65535, 32896, 0]], image=image, name=f"{image}.yaml",
                                   mode_of_image="I;16"))
        assert values(world) == [[0, -1, 100]], image


def test_image_path_may_be_absolute(tmp_path):
    (tmp_path / "elsewhere").mkdir()
    path = write_map(tmp_path / "elsewhere", [[0, 254]])
    moved = tmp_path / "moved.yaml"
    data = yaml.safe_load(path.read_text())
    data["image"] = str(tmp_path / "elsewhere" / "map.pgm")
    moved.write_text(yaml.safe_dump(data))
    assert values(load_map(moved)) == [[100, 0]]


# ---------------------------------------------------------------------------------------
# Unknown cells: obstacles, and `piano check` counts them


def test_unknown_cells_are_obstacles_and_check_counts_them(tmp_path, capsys):
    pixels = np.full((100, 100), 254)
    pixels[:2, :] = pixels[-2:, :] = pixels[:, :2] = pixels[:, -2:] = 0
    pixels[10:20, 80:90] = 205  # p = 0.196: free
    pixels[80:90, 80:90] = 128  # p = 0.498: unknown, 100 cells, x in [80, 90), y in [10, 20)
    map_path = write_map(tmp_path, pixels)
    world = load_map(map_path)
    assert world.unknown_cells == 100 and world.occupied[10:20, 80:90].all()
    assert blocked(world, 85.5, 15.5) and not blocked(world, 85.5, 85.5)
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(yaml.safe_dump({"map": "map.yaml", "start": {"x": 30.0, "y": 30.0},
                                        "goal": {"x": 30.0, "y": 75.0, "half_size": 10.0}}))
    assert not pose_is_free(world, ObjectSpec(), 70.0, 25.0, 0.0)  # would overlap the unknown block
    assert pose_is_free(world, ObjectSpec(), 70.0, 45.0, 0.0)
    report = check_scenario(load_scenario(scenario))
    assert report.unknown_cells == 100 and report.ok
    assert report.free_fraction == pytest.approx((96 * 96 - 100) / 100 ** 2)
    assert "unknown cells: 100 (counted as obstacles)" in format_report(report)
    from piano_bringup.cli import main

    assert main(["check", str(scenario)]) == 0
    assert "unknown cells: 100 (counted as obstacles)" in capsys.readouterr().out


def test_shipped_worlds_have_no_unknown_cells():
    for name in ("open", "room"):
        report = check_scenario(load(name))
        assert report.unknown_cells == 0
        assert "unknown cells: 0 (counted as obstacles)" in format_report(report)


# ---------------------------------------------------------------------------------------
# A scenario in metres


def metre_world(tmp_path: Path) -> Path:
    """6 x 4 m at 0.05 m (120 x 80 px), origin (-3, -2): a 0.1 m border and a wall at x in [-0.1, 0.1)
    with a door 0.7 m wide at y in [0.3, 1.0); a 1.0 x 0.5 m object goes from the left to the right."""
    pixels = np.full((80, 120), 254)
    pixels[:2, :] = pixels[-2:, :] = pixels[:, :2] = pixels[:, -2:] = 0
    pixels[:, 58:62] = 0  # columns 58..61: x in [-0.1, 0.1)
    pixels[80 - 60:80 - 46, 58:62] = 254  # cells iy 46..59: y in [0.3, 1.0)
    write_map(tmp_path, pixels, image="metres.pgm", name="metres_map.yaml", resolution=0.05,
              origin=[-3.0, -2.0, 0.0])
    path = tmp_path / "metres.yaml"
    path.write_text(yaml.safe_dump({"map": "metres_map.yaml", "start": {"x": -1.5, "y": -1.0, "theta": 0.0},
                                    "goal": {"x": 1.5, "y": 1.0, "half_size": 0.3},
                                    "object": {"length": 1.0, "width": 0.5}}))
    return path


def test_scenario_in_metres_loads_and_checks(tmp_path, capsys):
    path = metre_world(tmp_path)
    scenario = load(path)
    world = scenario.map
    assert (world.cols, world.rows, world.resolution) == (120, 80, 0.05)
    assert (world.origin_x, world.origin_y) == (-3.0, -2.0)
    assert world.width == pytest.approx(6.0) and world.height == pytest.approx(4.0)
    assert blocked(world, 0.0, 0.0) and not blocked(world, 0.0, 0.65) and blocked(world, 0.0, 1.05)
    assert pose_is_free(world, scenario.object, -1.5, -1.0, 0.0)
    report = check_scenario(scenario)
    assert report.ok, format_report(report)
    assert report.unknown_cells == 0
    assert report.narrowest_passage == pytest.approx(0.7)  # the door: 14 cells of 0.05 m
    assert report.needs_rotation  # 0.7 m < the object's 1.0 m length
    from piano_bringup.cli import main

    assert main(["check", str(path)]) == 0
    out = capsys.readouterr().out
    assert "6 x 4 world units (120 x 80 cells, resolution 0.05, origin (-3, -2))" in out
    assert "unknown cells: 0" in out and "result: ok" in out


# ---------------------------------------------------------------------------------------
# Broken map files: one line naming the file and the field


def broken(tmp_path: Path, **fields) -> tuple[Path, WorldError]:
    image = fields.pop("image", "map.pgm")
    path = write_map(tmp_path, [[254, 0]], **fields)
    data = yaml.safe_load(path.read_text())
    data.pop("image") if image is None else data.update(image=image)
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(WorldError) as info:
        load_map(path)
    return path, info.value


@pytest.mark.parametrize("fields, field, words", [
    ({"image": None}, "image", "missing"),
    ({"image": "gone.pgm"}, "image", "not found"),
    ({"resolution": None}, "resolution", "missing"),
    ({"resolution": -0.05}, "resolution", "positive"),
    ({"origin": None}, "origin", "missing"),
    ({"origin": [1.0, 2.0]}, "origin", "[x, y, yaw]"),
    ({"origin": [0.0, 0.0, 0.5]}, "origin", "rotated"),
    ({"negate": None}, "negate", "missing"),
    ({"negate": 2}, "negate", "0 or 1"),
    ({"occupied_thresh": None}, "occupied_thresh", "missing"),
    ({"free_thresh": None}, "free_thresh", "missing"),
    ({"free_thresh": 0.7, "occupied_thresh": 0.6}, "free_thresh",
     "free_thresh (0.7) < occupied_thresh (0.6)"),
    ({"free_thresh": 0.5, "occupied_thresh": 0.5}, "free_thresh", "<"),
    ({"free_thresh": -0.1}, "free_thresh", "at least 0"),
    ({"occupied_thresh": 1.5}, "occupied_thresh", "at most 1"),
    ({"mode": "colour"}, "mode", "trinary, scale, raw"),
    ({"mode": 3}, "mode", "trinary, scale, raw"),
])
def test_broken_map_is_refused_in_one_line(tmp_path, fields, field, words):
    path, error = broken(tmp_path, **fields)
    message = str(error)
    assert "\n" not in message and message.startswith(f"{path}: {field}: "), message
    assert error.field == field and words in message, message


def test_broken_map_through_piano_check_is_one_line_exit_2(tmp_path, capsys):
    path = metre_world(tmp_path)
    map_path = tmp_path / "metres_map.yaml"
    data = yaml.safe_load(map_path.read_text())
    data["mode"] = "ternary"
    map_path.write_text(yaml.safe_dump(data))
    from piano_bringup.cli import main

    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{map_path}: mode: " in err[0] and "'ternary'" in err[0], err


def test_an_image_that_is_a_directory_is_named(tmp_path):
    (tmp_path / "map.pgm").mkdir()
    path = tmp_path / "map.yaml"
    path.write_text(yaml.safe_dump({"image": "map.pgm", "resolution": 1.0, "origin": [0, 0, 0], "negate": 0,
                                    "occupied_thresh": 0.65, "free_thresh": 0.25}))
    with pytest.raises(WorldError) as info:
        load_map(path)
    assert str(info.value).startswith(f"{path}: image: ") and "\n" not in str(info.value)
