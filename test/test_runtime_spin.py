"""piano_contract.runtime.spin when the context goes away under it: rclpy's signal handler may shut the
context down while the executor builds its wait set, and rclpy then raises RCLError ("the given context
is not valid"); spin turns that into the ExternalShutdownException every node's main handles (the
recorder, on SIGTERM, once exited 1 with that traceback instead of finishing its bag)."""

from __future__ import annotations

import pytest
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation

from piano_contract import runtime


@pytest.fixture
def executor():
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    yield executor, context
    executor.shutdown()
    rclpy.try_shutdown(context=context)


def test_a_context_shut_down_while_the_wait_set_is_built_is_an_external_shutdown(executor, monkeypatch):
    executor, context = executor

    def shut_down_then_fail(*_):
        rclpy.shutdown(context=context)  # what rclpy's SIGTERM handler does, at the worst moment
        raise rclpy_implementation.RCLError("failed to initialize wait set: the given context is not valid")

    monkeypatch.setattr(runtime, "spin_slice", shut_down_then_fail)
    with pytest.raises(ExternalShutdownException):
        runtime.spin(executor, context)


def test_an_rcl_error_with_the_context_valid_is_not_hidden(executor, monkeypatch):
    executor, context = executor

    def fail(*_):
        raise rclpy_implementation.RCLError("something else went wrong")

    monkeypatch.setattr(runtime, "spin_slice", fail)
    with pytest.raises(rclpy_implementation.RCLError, match="something else"):
        runtime.spin(executor, context)


def test_spin_returns_when_the_context_is_shut_down_between_slices(executor, monkeypatch):
    executor, context = executor
    slices = []

    def one_slice(*_):
        slices.append(1)
        rclpy.shutdown(context=context)

    monkeypatch.setattr(runtime, "spin_slice", one_slice)
    runtime.spin(executor, context)
    assert slices == [1]
