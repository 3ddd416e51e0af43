"""Record the step-rate topics of every N-th episode only (recorder parameter `record_every`). No rclpy.

The episode of a message is the episode of the step record (/piano/step) with the same stamp:
the simulator stamps everything that answers observation k with t_k. A step-rate message whose
stamp is newer than the last record seen waits (briefly) for that record; a message without a
stamp (e.g. a MarkerArray), or with an older stamp never seen on a record, goes with the current
episode. Topics in `keep_topics` (per-episode statistics, the map, the value grid) are always
recorded whole.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable

Message = tuple[str, bytes, int, int | None]  # topic, data, receive time ns, publish time ns


class EpisodeFilter:
    def __init__(self, every: int, keep_topics: Iterable[str], *, memory: int = 256):
        if every < 1:
            raise ValueError("record_every must be >= 1")
        self.every = every
        self.keep_topics = set(keep_topics)
        self.memory = memory
        self._known: OrderedDict[int, bool] = OrderedDict()  # record stamp -> recorded?
        self._last_stamp = -1
        self._keep = True  # before the first record: keep
        self._pending: list[tuple[int, Message]] = []  # (stamp, message) waiting for their record
        self.dropped = 0

    def keeps(self, episode: int) -> bool:
        return episode % self.every == 0

    def offer(self, message: Message, stamp: int | None) -> list[Message]:
        """What to write now of a step-rate or kept message (the message, nothing, or later)."""
        if message[0] in self.keep_topics:
            return [message]
        if stamp is not None:
            known = self._known.get(stamp)
            if known is not None:
                return self._decide(message, known)
            if stamp > self._last_stamp:
                self._pending.append((stamp, message))
                return []
        return self._decide(message, self._keep)

    def on_record(self, message: Message, stamp: int, episode: int) -> list[Message]:
        """A step record: decides its own stamp's messages (and any older waiting ones)."""
        keep = self.keeps(episode)
        self._known[stamp] = keep
        while len(self._known) > self.memory:
            self._known.popitem(last=False)
        self._last_stamp = max(self._last_stamp, stamp)
        self._keep = keep
        out = self._decide(message, keep)
        still = []
        for waiting_stamp, waiting in self._pending:
            if waiting_stamp <= stamp:
                out += self._decide(waiting, self._known.get(waiting_stamp, keep))
            else:
                still.append((waiting_stamp, waiting))
        self._pending = still
        return out

    def expire(self, now_ns: int, older_than_ns: int) -> list[Message]:
        """Waiting messages received more than `older_than_ns` ago, decided by the current episode
        (their record never came); all of them when older_than_ns < 0 (closing)."""
        out, still = [], []
        for waiting_stamp, waiting in self._pending:
            if older_than_ns < 0 or now_ns - waiting[2] > older_than_ns:
                out += self._decide(waiting, self._keep)
            else:
                still.append((waiting_stamp, waiting))
        self._pending = still
        return out

    def _decide(self, message: Message, keep: bool) -> list[Message]:
        if keep:
            return [message]
        self.dropped += 1
        return []
