"""bench/bench_rclpy_floor.py: its in-process measurement runs and gives positive, finite figures.

A second or two: a few small batches on an rclpy context of its own, in a random domain (100..200)
with localhost-only discovery. The section written to docs/BENCHMARKS.md is not touched.
"""

import math
import random
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy", reason="rclpy is not importable: run after `. scripts/setup.sh`")

BENCH = Path(__file__).resolve().parents[1] / "bench"
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

import bench_rclpy_floor as floor  # noqa: E402


@pytest.fixture(autouse=True)
def isolated(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", str(random.randint(100, 200)))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


@pytest.mark.parametrize("kind", list(floor.EXECUTORS))
@pytest.mark.parametrize("subscribers", [0, 3])
def test_in_process_measurement(kind: str, subscribers: int) -> None:
    timing = floor.measure_in_process(kind, "JointState", subscribers, count=50, reps=2)
    assert len(timing.wall) == len(timing.cpu) == 2
    assert all(math.isfinite(v) and v > 0 for v in timing.wall + timing.cpu)


def test_floor_arithmetic() -> None:
    rounds = {1: 30.0, 3: 70.0, 7: 150.0}  # exactly a = 10, b = 20
    assert floor.fit(rounds) == pytest.approx((10.0, 20.0))
