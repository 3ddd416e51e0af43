"""The viz node (piano_sim viz_node) on the batched contract: from ONE copy (`copy`) of each
/piano/observation it publishes the pose, the footprint (the scenario's object at that pose), the
rays (from the corners, as long as the observation's ranges, coloured by level), the path (every
path_period observations and at the end, thinned evenly), one EpisodeStats per finished episode,
and the training agent's direction of that copy at its centre (none when NaN); everything drawn
above the map (z > 0); malformed input is dropped and counted.

Most tests call the node's callbacks with messages built by the codec's writers (no middleware);
the take tests and the goal go through rclpy in this process."""

from __future__ import annotations

import math
import time
from collections import defaultdict

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402

from piano_contract import codec, names, runtime  # noqa: E402
from piano_contract.encoding import RAY_OFFSETS, quantise  # noqa: E402

PERIOD = codec.period_ns(0.01)
RANGE_MAX = 30.0


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


# -- building input ------------------------------------------------------------------------------
def _batch(stamp: int, rows: list[dict], *, done: bool = False) -> codec.ObservationBatch:
    """An observation of len(rows) copies; each row's keys override the defaults below."""
    defaults = {"copy": 0, "episode": 0, "step": 1, "x": 50.0, "y": 40.0, "theta": 0.0, "collided": False,
                "moved": True, "reached": False, "terminated": False, "truncated": False, "learning": True,
                "path_length": 0.0, "collisions": 0, "ranges": np.full((4, 5), np.inf, np.float32)}
    rows = [{**defaults, "copy": i, **row} for i, row in enumerate(rows)]

    def column(key, dtype):
        return np.array([r[key] for r in rows], dtype=dtype)

    return codec.ObservationBatch(
        stamp, done, column("copy", np.int64), column("episode", np.int64), column("step", np.int64),
        column("x", np.float64), column("y", np.float64), column("theta", np.float64),
        *(column(k, bool) for k in ("collided", "moved", "reached", "terminated", "truncated", "learning")),
        path_length=column("path_length", np.float64), collisions=column("collisions", np.int64),
        ranges=np.stack([np.asarray(r["ranges"], np.float32).reshape(4, 5) for r in rows]),
        range_max=RANGE_MAX)


def _observation(stamp: int, rows: list[dict] | None = None, **row):
    """The piano_interfaces/Observation of _batch (one copy given by keywords, or rows)."""
    return codec.ObservationWriter(RANGE_MAX).fill(_batch(stamp, rows if rows is not None else [row]))


def _direction(stamp: int, directions: list[float]):
    return codec.DirectionWriter().fill(stamp, np.arange(len(directions)), np.array(directions, np.float64))


# -- capturing output ----------------------------------------------------------------------------
def _pose(m) -> tuple:
    q = m.pose.orientation
    return (codec.stamp_ns(m.header.stamp), m.header.frame_id, m.pose.position.x, m.pose.position.y,
            m.pose.position.z, codec.quaternion_to_yaw(q.x, q.y, q.z, q.w))


def _rays(data: bytes):
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import MarkerArray

    return deserialize_message(data, MarkerArray)


def _viz(context, **params):
    """A VizNode whose publishers record (copies of) what they are given: it reuses its messages."""
    from piano_sim.viz_node import VizNode

    node = VizNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    sent = defaultdict(list)
    node.pose_pub.publish = lambda m: sent["pose"].append(_pose(m))
    node.direction_pub.publish = lambda m: sent["direction"].append(_pose(m))
    node.footprint_pub.publish = lambda m: sent["footprint"].append(
        (codec.stamp_ns(m.header.stamp), m.header.frame_id, [(p.x, p.y, p.z) for p in m.polygon.points]))
    node.rays_pub.publish = lambda data: sent["rays"].append(_rays(data))
    node.path_pub.publish = lambda m: sent["path"].append(
        [(p.pose.position.x, p.pose.position.y, p.pose.position.z) for p in m.poses])
    node.stats_pub.publish = lambda m: sent["stats"].append(m)  # a new message each time
    return node, sent


@pytest.fixture
def viz(context):
    nodes = []

    def make(**params):
        node, sent = _viz(context, **params)
        nodes.append(node)
        return node, sent

    yield make
    for node in nodes:
        node.destroy_node()


def _footprint_of_the_simulator(x: float, y: float, theta: float) -> np.ndarray:
    from piano_sim.env import PianoEnv
    from piano_sim.world import load

    env = PianoEnv(load("open"))
    env.x, env.y, env.theta = x, y, theta
    return env.footprint()


# -- what is drawn -------------------------------------------------------------------------------
LEVELLED = np.array([[0.0, 6.5, 12.5, 18.5, 24.5], [np.inf, 29.9, 30.0, 45.0, 3.0],
                     [np.inf] * 5, [5.99, 6.0, 11.99, 12.0, 0.5]], np.float32)
LEVELS = np.array([[0, 1, 2, 3, 4], [5, 4, 5, 5, 0], [5] * 5, [0, 1, 1, 2, 0]])


def test_pose_footprint_and_rays_of_an_observation(viz):
    from piano_sim.physics import PUSH_ANGLES
    from piano_sim.ray_markers import LEVEL_COLOURS

    node, sent = viz(scenario="open")
    stamp, x, y, theta = 7 * PERIOD, 60.0, 50.0, 0.3
    node._on_observation(_observation(stamp, x=x, y=y, theta=theta, ranges=LEVELLED))
    assert sent["pose"] == [(stamp, "map", x, y, pytest.approx(0.5), pytest.approx(theta))]
    ((foot_stamp, frame, corners),) = sent["footprint"]
    assert (foot_stamp, frame) == (stamp, "map")
    np.testing.assert_allclose(np.array(corners)[:, :2], _footprint_of_the_simulator(x, y, theta), atol=1e-5)
    ((rays),) = sent["rays"]
    assert node.published_rays == 1 and len(rays.markers) == 4
    for i, marker in enumerate(rays.markers):
        assert (marker.header.frame_id, codec.stamp_ns(marker.header.stamp)) == ("map", stamp)
        assert (marker.ns, marker.id, marker.type) == ("rays", i, marker.LINE_LIST)
        assert len(marker.points) == len(marker.colors) == 10
        for j in range(len(RAY_OFFSETS)):
            start, end = marker.points[2 * j], marker.points[2 * j + 1]
            assert (start.x, start.y) == pytest.approx(tuple(corners[i][:2]), abs=1e-5)
            dx, dy = end.x - start.x, end.y - start.y
            r = float(LEVELLED[i, j])
            length = r if math.isfinite(r) else RANGE_MAX
            assert math.hypot(dx, dy) == pytest.approx(length, rel=1e-6, abs=1e-9)
            angle = theta + PUSH_ANGLES[i] + RAY_OFFSETS[j]  # the corner's diagonal + the ray's offset
            assert (dx, dy) == pytest.approx((length * math.cos(angle), length * math.sin(angle)), abs=1e-5)
            for colour in (marker.colors[2 * j], marker.colors[2 * j + 1]):
                expected = LEVEL_COLOURS[LEVELS[i, j]]
                assert (colour.r, colour.g, colour.b, colour.a) == pytest.approx(tuple(expected))
    np.testing.assert_array_equal(quantise(LEVELLED, RANGE_MAX), LEVELS)  # the levels above are the codec's
    red, green = rays.markers[0].colors[0], rays.markers[2].colors[0]  # range 0, nothing within range
    assert (red.r, red.g) == (1.0, 0.0) and (green.r, green.g) == (0.0, 1.0)


def test_the_chosen_copy_of_a_three_copy_batch_is_drawn(viz):
    node, sent = viz(scenario="open", copy=1)
    rows = [{"x": 20.0 + 10 * c, "y": 30.0 + c, "theta": 0.1 * c, "episode": 5 + c, "step": 3,
             "ranges": np.full((4, 5), 3.0 * (c + 1), np.float32)} for c in range(3)]
    node._on_observation(_observation(PERIOD, rows))
    assert [p[2:4] for p in sent["pose"]] == [(30.0, 31.0)]
    np.testing.assert_allclose(np.array(sent["footprint"][0][2])[:, :2],
                               _footprint_of_the_simulator(30.0, 31.0, 0.1), atol=1e-5)
    start, end = sent["rays"][0].markers[0].points[:2]
    assert math.hypot(end.x - start.x, end.y - start.y) == pytest.approx(6.0)  # copy 1's ranges
    node._on_direction(_direction(PERIOD, [0.0, 1.25, -2.0]))
    assert [(d[2], d[3], d[5]) for d in sent["direction"]] == [(30.0, 31.0, pytest.approx(1.25))]
    # copy 0 and 2 end their episodes: no statistics; copy 1 ends its: one, of copy 1
    rows[0]["terminated"] = rows[2]["truncated"] = True
    node._on_observation(_observation(2 * PERIOD, rows))
    assert sent["stats"] == []
    rows[1].update(truncated=True, step=9, collisions=4, path_length=12.5)
    node._on_observation(_observation(3 * PERIOD, rows))
    ((stats),) = sent["stats"]
    assert (stats.copy, stats.episode, stats.steps, stats.collisions, stats.reached) == (1, 6, 9, 4, False)


def test_a_copy_not_in_the_batch_draws_nothing_and_is_counted(viz):
    node, sent = viz(scenario="open", copy=5)
    node._on_observation(_observation(PERIOD, [{}, {}, {}]))
    node._on_direction(_direction(PERIOD, [0.0, 0.0, 0.0]))
    assert not any(sent.values()) and node.missing_copy == 1 and node.drawn == 0
    assert node.rejects.total == 0  # not malformed


def test_the_direction_is_drawn_at_the_centre_and_not_when_nan(viz):
    node, sent = viz(scenario="open")
    node._on_observation(_observation(PERIOD, x=70.0, y=80.0, theta=0.4))
    node._on_direction(_direction(PERIOD, [math.pi / 4]))
    assert sent["direction"] == [(PERIOD, "map", 70.0, 80.0, pytest.approx(0.5), pytest.approx(math.pi / 4))]
    node._on_observation(_observation(2 * PERIOD, x=74.0, y=80.0, terminated=True))
    node._on_direction(_direction(2 * PERIOD, [math.nan]))  # the episode ended: no direction
    assert len(sent["direction"]) == 1
    # a direction that overtook its observation waits for it
    node._on_direction(_direction(3 * PERIOD, [-math.pi / 2]))
    assert len(sent["direction"]) == 1
    node._on_observation(_observation(3 * PERIOD, x=50.0, y=40.0, step=0))
    assert sent["direction"][-1] == (3 * PERIOD, "map", 50.0, 40.0, pytest.approx(0.5),
                                     pytest.approx(-math.pi / 2))


def test_episode_stats_one_per_finished_episode(viz):
    node, sent = viz(scenario="open")
    k = 0
    for episode, (steps, end) in enumerate([(25, "terminated"), (10, "truncated")]):
        for step in range(steps + 1):
            last = step == steps
            node._on_observation(_observation(k * PERIOD, episode=episode, step=step, x=50.0 + step,
                                              collisions=step // 3, path_length=float(step),
                                              reached=last and end == "terminated", learning=episode == 0,
                                              **{end: last}))
            k += 1
        assert len(sent["stats"]) == episode + 1
    first, second = sent["stats"]
    assert (first.header.frame_id, codec.stamp_ns(first.header.stamp)) == ("map", 25 * PERIOD)
    assert (first.copy, first.episode, first.steps, first.collisions, first.reached, first.learning,
            first.path_length) == (0, 0, 25, 8, True, True, 25.0)
    assert (second.episode, second.steps, second.collisions, second.reached, second.learning) == \
        (1, 10, 3, False, False)
    assert node.drawn == k == 37


def test_without_a_scenario_no_footprint_nor_rays(viz):
    node, sent = viz()
    node._on_observation(_observation(PERIOD, x=12.0, y=13.0))
    node._on_direction(_direction(PERIOD, [1.0]))
    assert len(sent["pose"]) == len(sent["direction"]) == len(sent["path"]) == 1
    assert sent["footprint"] == sent["rays"] == [] and node.published_rays == 0


def test_path_every_period_and_at_the_end(viz):
    node, sent = viz(scenario="open", path_period=10)
    for k in range(26):
        node._on_observation(_observation(k * PERIOD, step=k, x=50.0 + 2 * k, truncated=k == 25))
    # the first observation at once (k = 0), then every 10 (k = 10, 20), then the episode's last one
    assert [len(p) for p in sent["path"]] == [1, 11, 21, 26]
    assert sent["path"][-1][-1][:2] == (100.0, 40.0)
    node._on_observation(_observation(26 * PERIOD, episode=1, step=0, x=5.0))  # a new episode: reset
    assert [p[:2] for p in sent["path"][-1]] == [(5.0, 40.0)]


def test_a_long_path_is_thinned_evenly_and_keeps_its_ends(viz):
    """Past path_max_points every other point goes and the spacing doubles: the points stay evenly
    spread (newer ones are not denser than older ones), first and last observation kept."""
    node, sent = viz(scenario="open", path_period=1000, path_spacing=1.0, path_max_points=10)
    steps = 200
    for k in range(steps + 1):  # 1 unit to the right per observation
        node._on_observation(_observation(k * 1_000_000, step=k, x=10.0 + k, y=50.0, terminated=k == steps))
    xs = [x for x, _, _ in sent["path"][-1]]
    assert len(xs) <= 10 and xs[0] == 10.0 and xs[-1] == 10.0 + steps
    gaps = np.diff(xs[:-1])  # the last point is the episode's end, wherever it fell
    assert gaps.min() == gaps.max() == 32.0  # 200 observations, halved 5 times: every 32nd


def test_everything_drawn_is_above_the_map(context, viz):
    """The map is at z = 0 and a viewer draws it opaque: each drawn item has z > 0, in the order
    goal < path < footprint < rays < pose = direction (LAYERS), the goal as delivered (transient local)."""
    from visualization_msgs.msg import Marker

    from piano_sim.viz_node import LAYERS

    node, sent = viz(scenario="open")
    node._on_observation(_observation(PERIOD, step=0, ranges=LEVELLED))
    node._on_direction(_direction(PERIOD, [0.5]))
    heights = {"pose": {p[4] for p in sent["pose"]}, "direction": {p[4] for p in sent["direction"]},
               "footprint": {z for _, _, corners in sent["footprint"] for _, _, z in corners},
               "path": {z for path in sent["path"] for _, _, z in path},
               "rays": {m.pose.position.z + p.z for rays in sent["rays"] for m in rays.markers
                        for p in m.points}}
    # the goal, through the middleware, as a viewer joining late receives it
    goals = []
    listener = rclpy.create_node("goal_listener", context=context)
    listener.create_subscription(Marker, names.GOAL_TOPIC, goals.append, codec.MAP_QOS)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(listener)
    try:
        deadline = time.monotonic() + 10.0
        while not goals and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        listener.destroy_node()
    (goal,) = goals
    assert goal.header.frame_id == "map" and len(goal.points) == 5
    assert (goal.points[0].x, goal.points[0].y) == (30.0, 140.0)  # open's goal (50, 160), half size 20
    heights["goal"] = {goal.pose.position.z + p.z for p in goal.points}
    for item, zs in heights.items():
        assert zs and all(z == pytest.approx(LAYERS[item]) for z in zs), (item, zs)
    assert 0 < LAYERS["goal"] < LAYERS["path"] < LAYERS["footprint"] < LAYERS["rays"] < LAYERS["pose"]
    assert LAYERS["direction"] == LAYERS["pose"]


def test_malformed_input_is_dropped_and_counted(viz):
    node, sent = viz(scenario="open")
    bad = _observation(PERIOD)
    bad.ranges = bad.ranges[:19]  # 19 ranges for one copy
    node._on_observation(bad)
    nan_pose = _observation(PERIOD)
    nan_pose.x[0] = math.nan
    node._on_observation(nan_pose)
    assert not any(sent.values())
    assert node.rejects.by_topic == {names.OBSERVATION_TOPIC: 2} and node.drawn == 0
    node._on_observation(_observation(PERIOD))  # the next good one is drawn
    bad_direction = _direction(PERIOD, [math.inf])
    node._on_direction(bad_direction)
    assert len(sent["pose"]) == 1 and sent["direction"] == []
    assert node.rejects.by_topic == {names.OBSERVATION_TOPIC: 2, names.DIRECTION_TOPIC: 1}


# -- parameters ----------------------------------------------------------------------------------
@pytest.mark.parametrize(("params", "reason"), [
    ({"copy": -1}, "parameter copy = -1 refused: must be an integer in 0..65535"),
    ({"copy": 70000}, "parameter copy = 70000 refused"),
    ({"copy": "one"}, "parameter copy = 'one' refused"),
    ({"scenario": "no_such_world"}, "parameter scenario = 'no_such_world' refused"),
    ({"path_max_points": 1}, "parameter path_max_points = 1 refused"),
    ({"take_period": -0.1}, "parameter take_period = -0.1 refused")])
def test_bad_parameters_are_refused_with_the_reason(context, params, reason):
    from piano_sim.viz_node import VizNode

    with pytest.raises(runtime.ParameterError, match=reason.replace("(", r"\(").replace(".", r"\.")):
        VizNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def test_parameters_are_described_and_fixed(viz):
    node, _ = viz(scenario="open", copy=2, rays_from="scenario")  # rays_from: gone, an override is ignored
    declared = ["scenario", "copy", "path_period", "path_spacing", "path_max_points", "take_period"]
    for name in declared:
        assert node.describe_parameter(name).description, name
        result = node.set_parameters([Parameter(name, value=node.get_parameter(name).value)])[0]
        assert not result.successful and "fixed at start" in result.reason
    assert node.drawn_copy == 2 and not node.has_parameter("rays_from")


# -- ray bytes -----------------------------------------------------------------------------------
def test_patched_ray_bytes_equal_the_message_built_field_by_field():
    """The bytes the viz node publishes decode to the MarkerArray rclpy would serialize from the
    same stamp, vertices and colours (every field compared, not just the patched ones)."""
    from rclpy.serialization import serialize_message

    from piano_sim.ray_markers import LEVEL_COLOURS, RAYS_Z, RayMarkerBytes, make_marker_array, ray_vertices

    template = RayMarkerBytes()
    rng = np.random.default_rng(3)
    for stamp in (0, 10_000_000, 4_000_000_123_456_789):
        corners = rng.uniform(-50, 50, (4, 2))
        ranges = rng.uniform(0, 40, (4, 5)).astype(np.float32)
        ranges[rng.random((4, 5)) < 0.3] = np.inf
        vertices, levels = ray_vertices(corners, float(rng.uniform(-3, 3)), ranges, 30.0)
        expected = make_marker_array()
        for i, marker in enumerate(expected.markers):
            assert marker.pose.position.z == RAYS_Z
            codec.set_stamp(marker.header.stamp, stamp)
            for j, (point, colour) in enumerate(zip(marker.points, marker.colors, strict=True)):
                point.x, point.y = float(vertices[i, j, 0]), float(vertices[i, j, 1])
                colour.r, colour.g, colour.b, colour.a = (float(v) for v in LEVEL_COLOURS[levels[i, j]])
        data = template.fill(stamp, vertices, levels)
        assert _rays(data) == expected  # (bytes differ: rclpy leaves CDR padding uninitialised)
        assert len(data) == len(serialize_message(expected))


def test_ray_fields_are_found_when_stale_bytes_repeat_a_sentinel():
    """rclpy leaves CDR padding uninitialised, so stale bytes may repeat a sentinel of the template:
    a field is where both serializations (two sets of sentinels) hold it, whatever else holds it."""
    from piano_sim.ray_markers import _Finder, _sentinel, _sentinel_template, _view

    bases = [250_000, 500_000]
    first, second = (bytearray(_sentinel_template(b)) for b in bases)
    colours = _view(first, "<", "f4")
    true_offset = int(np.flatnonzero(colours == _sentinel(bases[0], 2, 0, 0, 0))[0])
    stale = int(np.flatnonzero(colours == _sentinel(bases[0], 2, 3, 5, 1))[0])
    colours[stale] = _sentinel(bases[0], 2, 0, 0, 0)  # the first serialization holds it twice
    assert _Finder(bytes(first), bytes(second), bases, "<").index((2, 0, 0, 0), "f4") == true_offset
    with pytest.raises(RuntimeError, match=r"field \(2, 0, 0, 0\) found at 2 aligned offsets"):
        _Finder(bytes(first), bytes(first), [bases[0]] * 2, "<").index((2, 0, 0, 0), "f4")


def test_ray_colours_run_from_red_to_green():
    from piano_sim.ray_markers import LEVEL_COLOURS

    assert LEVEL_COLOURS.shape == (6, 4)
    assert tuple(LEVEL_COLOURS[0, :2]) == (1.0, 0.0) and tuple(LEVEL_COLOURS[-1, :2]) == (0.0, 1.0)
    assert (np.diff(LEVEL_COLOURS[:, 1]) >= 0).all() and (LEVEL_COLOURS[:, 3] == 1.0).all()


# -- taking input through the middleware ---------------------------------------------------------
def _spin_until(executor, done, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)


@pytest.mark.parametrize("take_period", [0.05, 0.0])
def test_observations_are_taken_by_the_timer_in_batches(context, take_period):
    """Through the middleware, on the SingleThreadedExecutor: with take_period > 0 every observation
    is drawn inside the take timer (the executor never dispatches them one by one), in order; with 0
    the executor calls back per observation. Either way every observation's rays are published."""
    from rclpy.executors import SingleThreadedExecutor

    from piano_interfaces.msg import Observation
    from piano_sim.viz_node import VizNode

    node = VizNode(context=context, parameter_overrides=[Parameter("scenario", value="open"),
                                                         Parameter("take_period", value=take_period)])
    rays = []
    node.rays_pub.publish = lambda data: rays.append(_rays(data).markers[0].header.stamp.nanosec)
    in_take, drawn = [False], []
    observation_subscription = node._inputs[0]
    draw = observation_subscription.callback
    observation_subscription.callback = lambda msg: (drawn.append(in_take[0]), draw(msg))

    def take_marked(take=node.take):
        in_take[0] = True
        take()
        in_take[0] = False

    for timer in node.timers:  # the take timer holds the bound method: wrap it there
        if timer.callback == node.take:
            timer.callback = take_marked
    feeder = rclpy.create_node("feeder", context=context)
    pub = feeder.create_publisher(Observation, names.OBSERVATION_TOPIC, codec.STEP_QOS)
    executor = SingleThreadedExecutor(context=context)
    for n in (node, feeder):
        executor.add_node(n)
    try:
        _spin_until(executor, lambda: pub.get_subscription_count() >= 1)
        stamps = [k * PERIOD for k in range(12)]
        for k, stamp in enumerate(stamps):
            pub.publish(_observation(stamp, [{"step": k, "x": 10.0 + k}, {"x": 99.0}]))
        _spin_until(executor, lambda: len(rays) >= len(stamps))
    finally:
        executor.shutdown()
        feeder.destroy_node()
        node.destroy_node()
    assert rays == [s % 1_000_000_000 for s in stamps]
    assert drawn == [take_period > 0] * len(stamps)


def test_a_take_of_many_observations_draws_each_direction_at_its_observation(context):
    """80 observations and their directions queued before one take. Taken in the order received,
    each direction finds its observation's centre; taken topic by topic, the 80 observations would
    come first and the oldest would be forgotten (the node keeps the 64 newest centres)."""
    from rclpy.executors import SingleThreadedExecutor

    from piano_interfaces.msg import Direction, Observation
    from piano_sim.viz_node import RECENT, VizNode

    node = VizNode(context=context, parameter_overrides=[Parameter("scenario", value="open"),
                                                         Parameter("copy", value=1)])
    directions = []
    node.direction_pub.publish = lambda m: directions.append(_pose(m))
    feeder = rclpy.create_node("feeder", context=context)
    observation_pub = feeder.create_publisher(Observation, names.OBSERVATION_TOPIC, codec.STEP_QOS)
    direction_pub = feeder.create_publisher(Direction, names.DIRECTION_TOPIC, codec.STEP_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    count = 80
    assert count > RECENT
    try:
        deadline = time.monotonic() + 10.0
        while any(p.get_subscription_count() < 1 for p in (observation_pub, direction_pub)) and \
                time.monotonic() < deadline:
            time.sleep(0.05)
        for k in range(count):  # nothing is taken meanwhile: not spun
            observation_pub.publish(_observation(k * PERIOD, [{}, {"step": k, "x": 10.0 + k, "y": 20.0}]))
            direction_pub.publish(_direction(k * PERIOD, [0.0, 0.01 * k]))
        time.sleep(0.5)  # delivered into the viz node's queues
        _spin_until(executor, lambda: len(directions) >= count)
    finally:
        executor.shutdown()
        feeder.destroy_node()
        node.destroy_node()
    assert [(d[0], d[2], d[3]) for d in directions] == [(k * PERIOD, 10.0 + k, 20.0) for k in range(count)]
    assert [d[5] for d in directions] == pytest.approx([0.01 * k for k in range(count)])


def test_lines_follow_the_object(viz, tmp_path):
    """The rays' and the goal's lines and the path's spacing are the paper's (0.8, 2, 1 units) for its
    40 x 20 object and scale with the scenario's: a 1.6 x 0.8 m object draws 0.032 m rays, not 0.8 m ones."""
    from test_lengths import write_world

    from piano_sim.world import load

    for scenario, scale in (("open", 1.0), (str(write_world(tmp_path, 0.04)), 0.04)):
        node, sent = viz(scenario=scenario)
        node._on_observation(_observation(PERIOD, step=0, ranges=LEVELLED))
        widths = [m.scale.x for m in sent["rays"][-1].markers]
        assert widths == pytest.approx([0.8 * scale] * 4)
        assert node._goal_marker(load(scenario).goal).scale.x == pytest.approx(2.0 * scale)
        assert node.path_spacing == pytest.approx(scale)
    node, _ = viz(scenario=str(write_world(tmp_path / "given", 0.04)), path_spacing=0.5)
    assert node.path_spacing == 0.5  # a spacing given is kept
