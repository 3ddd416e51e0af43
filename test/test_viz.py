"""The viz node (piano_sim viz_node): its rays start at the object's corners and end at the
simulator's hit points, the same whether it reads the corners off /piano/footprint or computes them
from the scenario and the record, and whether it reads the ranges off the scans or casts them with
the simulator's sensor model; its path is published every path_period records and at the end.

Callbacks are driven directly with the messages the simulator would publish (no middleware)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402

from piano_contract import codec, names, runtime  # noqa: E402
from piano_contract.encoding import RAY_OFFSETS  # noqa: E402


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def _viz(context, **params):
    from piano_sim.viz_node import VizNode

    node = VizNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    sent = {"rays": [], "path": [], "stats": []}
    # copy what is published: the node reuses its message objects
    node.rays_pub.publish = lambda data: sent["rays"].append(
        [[(p.x, p.y) for p in mk.points] for mk in _rays(data).markers])
    node.path_pub.publish = lambda m: sent["path"].append(len(m.poses))
    node.stats_pub.publish = lambda m: sent["stats"].append(list(m.position))
    return node, sent


def _rays(data: bytes):
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import MarkerArray

    return deserialize_message(data, MarkerArray)


def _observations(steps: int):
    """(stamp, observation, footprint, record fields) of the first steps of an episode on open."""
    from piano_sim.env import PianoEnv
    from piano_sim.world import load

    env = PianoEnv(load("open"))
    obs, _ = env.reset(seed=0)
    out = []
    for k in range(steps + 1):
        final = k == steps
        out.append((codec.observation_stamp_ns(k, codec.period_ns(0.01)), obs, env.footprint(), k, final))
        if not final:
            obs, *_ = env.step(k * 37 % 256)
    return out


def _feed(node, observations, *, footprint: bool) -> None:
    writer, scans = codec.StepRecordWriter(), [codec.ScanWriter(i) for i in range(4)]
    foot = codec.FootprintWriter()
    for stamp, obs, corners, k, final in observations:
        for i in range(4):
            node._scan_callback(i)(scans[i].fill(stamp, obs.ranges[i]))
        if footprint:
            node._on_footprint(foot.fill(stamp, corners))
        node._on_step(writer.fill(stamp, 0, k, obs.x, obs.y, obs.theta, False, True, False, False, final,
                                  True, final, 0.0, 0))


@pytest.mark.parametrize("rays_from", ["scans", "auto"])
def test_rays_from_the_scenario_equal_rays_from_the_footprint_and_scans(context, rays_from):
    """With a scenario the corners come from the record's pose; with rays_from auto the ranges are
    cast with the simulator's sensor model too (and no scan is read): the same rays either way."""
    observations = _observations(30)
    with_scenario, sent = _viz(context, scenario="open", rays_from=rays_from)
    without, sent_footprint = _viz(context)
    try:
        expected = "scans" if rays_from == "scans" else "scenario"
        assert with_scenario.rays_from == expected and without.rays_from == "scans"
        scan_topics = {names.scan_topic(i) for i in range(4)}
        subscribed = {sub.topic_name for sub in with_scenario.subscriptions}
        assert (scan_topics <= subscribed) == (rays_from == "scans")
        _feed(with_scenario, observations, footprint=False)
        _feed(without, observations, footprint=True)
        assert len(sent["rays"]) == len(sent_footprint["rays"]) == len(observations)  # one per observation
        assert without.published_rays == 31
        np.testing.assert_allclose(np.array(sent["rays"]), np.array(sent_footprint["rays"]), atol=1e-9)
        # geometry: ray j of corner i starts at the corner and has the simulator's range (or range_max)
        for rays, (_, obs, corners, _, _) in zip(sent["rays"], observations, strict=True):
            for i, points in enumerate(rays):
                for j in range(len(RAY_OFFSETS)):
                    (x0, y0), (x1, y1) = points[2 * j], points[2 * j + 1]
                    assert (x0, y0) == pytest.approx(tuple(corners[i]), abs=1e-9)
                    r = float(obs.ranges[i][j])
                    expected = r if math.isfinite(r) else 30.0
                    assert math.hypot(x1 - x0, y1 - y0) == pytest.approx(expected, rel=1e-6)
    finally:
        with_scenario.destroy_node()
        without.destroy_node()


def test_no_rays_until_every_part_of_the_observation_is_in(context):
    node, sent = _viz(context)  # no scenario: the corners come from /piano/footprint
    try:
        stamp, obs, corners, k, final = _observations(0)[0]
        _feed(node, [(stamp, obs, corners, k, final)], footprint=False)
        assert sent["rays"] == []  # the footprint is missing
        node._on_footprint(codec.FootprintWriter().fill(stamp, corners))
        assert len(sent["rays"]) == 1
    finally:
        node.destroy_node()


def test_path_every_period_and_at_the_end(context):
    node, sent = _viz(context, scenario="open", path_period=10)
    try:
        _feed(node, _observations(25), footprint=False)
        # the first record at once, then every 10 records, then the episode's last one
        assert len(sent["path"]) == 4
        assert sent["path"][-1] >= 2 and sent["stats"] and sent["stats"][-1][1] == 25
    finally:
        node.destroy_node()


def test_a_long_path_is_thinned_evenly_and_keeps_its_ends(context):
    """Past path_max_points every other point goes and the spacing doubles: the points stay evenly
    spread (newer ones are not denser than older ones), first and last record kept."""
    node, _ = _viz(context, scenario="open", path_period=1000, path_spacing=1.0, path_max_points=10)
    paths = []
    node.path_pub.publish = lambda m: paths.append([(p.pose.position.x, p.header.stamp.nanosec)
                                                    for p in m.poses])
    writer = codec.StepRecordWriter()
    try:
        steps = 200
        for k in range(steps + 1):  # 1 unit to the right per record
            final = k == steps
            node._on_step(writer.fill(k * 1_000_000, 0, k, 10.0 + k, 50.0, 0.0, False, True, False, False,
                                      final, True, final, 0.0, 0))
        xs = [x for x, _ in paths[-1]]
        assert len(xs) <= 10 and xs[0] == 10.0 and xs[-1] == 10.0 + steps
        gaps = np.diff(xs[:-1])  # the last point is the episode's end, wherever it fell
        assert gaps.min() == gaps.max() == 32.0  # 200 records, halved 5 times: every 32nd
    finally:
        node.destroy_node()


def test_patched_ray_bytes_equal_the_message_built_field_by_field():
    """The bytes the viz node publishes decode to the MarkerArray rclpy would serialize from the
    same stamp, vertices and colours (every field compared, not just the patched ones)."""
    from rclpy.serialization import serialize_message

    from piano_sim.ray_markers import LEVEL_COLOURS, RayMarkerBytes, make_marker_array, ray_vertices

    template = RayMarkerBytes()
    rng = np.random.default_rng(3)
    for stamp in (0, 10_000_000, 4_000_000_123_456_789):
        corners = rng.uniform(-50, 50, (4, 2))
        ranges = rng.uniform(0, 40, (4, 5)).astype(np.float32)
        ranges[rng.random((4, 5)) < 0.3] = np.inf
        vertices, levels = ray_vertices(corners, float(rng.uniform(-3, 3)), ranges, 30.0)
        expected = make_marker_array()
        for i, marker in enumerate(expected.markers):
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


@pytest.mark.parametrize(("params", "reason"), [({"rays_from": "laser"}, "choose auto, scenario or scans"),
                                                ({"rays_from": "scenario"}, "scenario parameter is empty")])
def test_bad_rays_from_is_refused_with_the_reason(context, params, reason):
    from piano_sim.viz_node import VizNode

    with pytest.raises(runtime.ParameterError, match=reason):
        VizNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def test_ray_colours_run_from_red_to_green():
    from piano_sim.ray_markers import LEVEL_COLOURS

    assert LEVEL_COLOURS.shape == (6, 4)
    assert tuple(LEVEL_COLOURS[0, :2]) == (1.0, 0.0) and tuple(LEVEL_COLOURS[-1, :2]) == (0.0, 1.0)
    assert (np.diff(LEVEL_COLOURS[:, 1]) >= 0).all() and (LEVEL_COLOURS[:, 3] == 1.0).all()


@pytest.mark.parametrize(("external", "rays_from"), [(None, "scenario"), ("piano_sim", "scans"),
                                                     ("corner0", "scenario")])
def test_a_recorded_run_draws_an_outside_simulators_rays_from_its_scans(tmp_path, external, rays_from):
    """The bringup's viz node casts the rays itself unless the simulator is an outside process."""
    from types import SimpleNamespace

    from piano_bringup.recording import Recording

    options = SimpleNamespace(record=tmp_path / "bag", record_every=1, record_replace=False, record_drain=1.0,
                              composed=False, external=external)
    plan = SimpleNamespace(kinds={}, nodes=[])
    Recording.prepare(options, plan, SimpleNamespace(path=tmp_path / "open.yaml"))
    (viz,) = [spec for spec in plan.nodes if spec.name == names.VIZ_NODE]
    assert viz.parameters["rays_from"] == rays_from


@pytest.mark.parametrize("take_period", [0.05, 0.0])
def test_step_records_are_taken_by_the_timer_in_batches(context, take_period):
    """Through the middleware, on the SingleThreadedExecutor: with take_period > 0 every record is
    drawn inside the take timer (the executor never dispatches them one by one), in order; with 0
    the executor calls back per record. Either way every record's rays are published."""
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from piano_sim.viz_node import VizNode

    node = VizNode(context=context, parameter_overrides=[Parameter("scenario", value="open"),
                                                         Parameter("take_period", value=take_period)])
    rays = []
    node.rays_pub.publish = lambda data: rays.append(_rays(data).markers[0].header.stamp.nanosec)
    in_take, drawn = [False], []
    step_subscription = node._inputs[-1]
    draw = step_subscription.callback
    step_subscription.callback = lambda msg: (drawn.append(in_take[0]), draw(msg))
    def take_marked(take=node.take):
        in_take[0] = True
        take()
        in_take[0] = False

    for timer in node.timers:  # the take timer holds the bound method: wrap it there
        if timer.callback == node.take:
            timer.callback = take_marked
    feeder = rclpy.create_node("feeder", context=context)
    pub = feeder.create_publisher(JointState, names.STEP_TOPIC, codec.STEP_QOS)
    executor = SingleThreadedExecutor(context=context)
    for n in (node, feeder):
        executor.add_node(n)
    try:
        while pub.get_subscription_count() < 1:
            executor.spin_once(timeout_sec=0.05)
        writer = codec.StepRecordWriter()
        stamps = [codec.observation_stamp_ns(k, codec.period_ns(0.01)) for k in range(12)]
        for k, stamp in enumerate(stamps):
            pub.publish(writer.fill(stamp, 0, k, 10.0 + k, 10.0, 0.0, False, True, False, False, False,
                                    True, False, 0.0, 0))
        deadline = time.monotonic() + 10.0
        while len(rays) < len(stamps) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        feeder.destroy_node()
        node.destroy_node()
    assert rays == [s % 1_000_000_000 for s in stamps]
    assert drawn == [take_period > 0] * len(stamps)


def test_a_take_of_many_observations_keeps_each_observations_parts_together(context):
    """rays_from scans: 80 observations (4 scans and a record each) queued before one take. Taken
    in the order received they draw 80 rays; taken topic by topic, the first corner's 80 scans
    would overflow the 64 observations `_add` keeps waiting for their other parts."""
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState, LaserScan

    from piano_sim.viz_node import VizNode

    node = VizNode(context=context, parameter_overrides=[Parameter("scenario", value="open"),
                                                         Parameter("rays_from", value="scans")])
    rays = []
    node.rays_pub.publish = lambda data: rays.append(_rays(data).markers[0].header.stamp.nanosec)
    feeder = rclpy.create_node("feeder", context=context)
    scan_pubs = [feeder.create_publisher(LaserScan, names.scan_topic(i), codec.STEP_QOS) for i in range(4)]
    step_pub = feeder.create_publisher(JointState, names.STEP_TOPIC, codec.STEP_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 10.0
        publishers = [*scan_pubs, step_pub]
        while any(p.get_subscription_count() < 1 for p in publishers) and time.monotonic() < deadline:
            time.sleep(0.05)
        observations = _observations(79)
        writer, scans = codec.StepRecordWriter(), [codec.ScanWriter(i) for i in range(4)]
        for stamp, obs, _corners, k, final in observations:  # nothing is taken meanwhile: not spun
            for i in range(4):
                scan_pubs[i].publish(scans[i].fill(stamp, obs.ranges[i]))
            step_pub.publish(writer.fill(stamp, 0, k, obs.x, obs.y, obs.theta, False, True, False, False,
                                         final, True, final, 0.0, 0))
        time.sleep(0.5)  # delivered into the viz node's queues
        while len(rays) < len(observations) and time.monotonic() < deadline + 10.0:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        feeder.destroy_node()
        node.destroy_node()
    assert rays == [stamp % 1_000_000_000 for stamp, *_ in observations]
