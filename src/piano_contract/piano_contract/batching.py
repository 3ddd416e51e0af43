"""Subscriptions read in batches by a timer, not one executor wake-up per message.

A node that need not answer a message at once (the recorder, the viz node) lets its messages wait
in the middleware's queue and takes all of them from one timer: a few executor wake-ups a second
instead of one per message, which costs more than the message's own work here (docs/BENCHMARKS.md,
"Taking messages" and "Viz node").

Give such subscriptions the `TakenByTimer` group and run the node on the SingleThreadedExecutor,
whose wait set skips a group that can never execute. The EventsExecutor ignores callback groups
and runs each subscription's callback per message: make that callback do the real work, and the
node is right on either executor.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from rclpy.callback_groups import CallbackGroup


class TakenByTimer(CallbackGroup):
    """Subscriptions that the executor never waits on: a timer of the node takes their messages."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


def take_all(subscription, limit: int, raw: bool | None = None) -> list[tuple[Any, dict]]:
    """The queued messages of `subscription`, oldest first, each with its message info (at most
    `limit`: a queue refilled as fast as it is taken does not hold the caller forever). `raw`:
    serialized bytes instead of messages (default: as the subscription was made)."""
    handle = subscription.handle
    raw = subscription.raw if raw is None else raw
    taken_messages = []
    for _ in range(limit):
        with handle:
            taken = handle.take_message(subscription.msg_type, raw)
        if taken is None:
            break
        taken_messages.append(taken)
    return taken_messages


def take_in_order(labelled: Iterable[tuple[Any, Any]], limit: int,
                  raw: bool | None = None) -> list[tuple[int, Any, Any]]:
    """The queued messages of every `(label, subscription)`, as `(received ns, label, message)` in
    the order the middleware received them (the order callbacks per message would have run; ties
    keep each subscription's own order). `limit` and `raw` as in take_all, per subscription."""
    taken = [(info["received_timestamp"], label, message)
             for label, subscription in labelled
             for message, info in take_all(subscription, limit, raw)]
    taken.sort(key=lambda entry: entry[0])
    return taken
