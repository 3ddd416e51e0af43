"""What of each message the recorder writes: some copies of the world (`copies`), the steps of every
N-th episode (`record_every`). No rclpy here.

Batch topics (piano_interfaces' Observation, Proposal, Direction, Command: a `uint16[] copy` field,
batch.py) are cut down to the chosen copies: a message holding none of them is not written, one
holding only chosen copies is written as received, any other is written again with the chosen
copies' slices only (its header and scalars unchanged).

With record_every N > 1, a copy's slice is kept when that copy's episode at the message's stamp is
a multiple of N. The episodes are the Observation's (`/piano/observation`, its per-copy `episode`):
everything that answers observation k is stamped t_k, so a Proposal, Direction or Command takes
the episodes of the Observation with its stamp. One newer than the last Observation waits for it
(at most `wait` s: flush calls `expire`), one older and never matched goes with each copy's
current episode. The other step-rate topics (the viz node's, of one copy) follow the episodes of
the *lead copy*, the smallest chosen one (copy 0 when all are); a MarkerArray goes by its first
marker's stamp (the recorder reads it from the bytes), a message without any stamp with the lead
copy's current episode. Topics in `keep_topics` (the map,
per-episode statistics, /clock, ...) are always written whole.

A batch message that cannot be read (not plain CDR, cut short, per-copy arrays that do not match
`copy`) is written as received, whole, and counted in `unreadable`: the recorder keeps what it
cannot cut rather than lose it.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable

import numpy as np

from .batch import Batch, BatchError, BatchLayout

Message = tuple[str, bytes, int, int | None]  # topic, data, receive time ns, publish time ns
EPISODE_TOPIC = "/piano/observation"  # the Observation: each copy's episode
EPISODE_FIELD = "episode"
ALL = None  # copies: every copy
PUBLISHED = object()  # offer's stamp: the message's publish time
_COPIES = 1 << 16  # copy indices are uint16


class EpisodeFilter:
    """`copies`: the copies to keep (ALL: every one); `every`: record_every; `keep_topics`: always whole.
    Feed it every message with `offer`; add each topic first (`add_topic`, with its batch layout)."""

    def __init__(self, every: int = 1, keep_topics: Iterable[str] = (), *,
                 copies: Iterable[int] | None = ALL, episode_topic: str = EPISODE_TOPIC, memory: int = 256):
        if every < 1:
            raise ValueError("record_every must be >= 1")
        self.every = every
        self.keep_topics = set(keep_topics)
        self.episode_topic = episode_topic
        self.memory = memory
        if copies is ALL:
            self.copies = None
            self.lead = 0
        else:
            chosen = sorted(set(int(c) for c in copies))
            if not chosen or chosen[0] < 0 or chosen[-1] >= _COPIES:
                raise ValueError(f"copies must be copy indices 0..{_COPIES - 1} (at least one), got {chosen}")
            self.copies = np.array(chosen, dtype=np.int64)
            self.lead = chosen[0]
        self._chosen = np.zeros(_COPIES, dtype=bool)
        self._chosen[self.copies if self.copies is not None else slice(None)] = True
        self._layouts: dict[str, BatchLayout | None] = {}
        # record_every: stamp of an Observation -> (its copies, whether each one's episode is kept)
        self._known: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._current = np.ones(_COPIES, dtype=bool)  # each copy's last known episode kept? (yes before any)
        self._last_stamp = -1
        self._pending: list[tuple[int, Message, Batch | None]] = []  # waiting for their Observation
        self.dropped = 0  # messages not written at all
        self.sliced = 0  # batch messages written with fewer copies than they held
        self.unreadable = 0  # batch messages that could not be read, written whole
        self.last_error = ""

    @property
    def active(self) -> bool:
        """False when everything passes unchanged (every copy, every episode)."""
        return self.copies is not None or self.every > 1

    def add_topic(self, topic: str, layout: BatchLayout | None) -> None:
        """A topic and the layout of its type (batch.batch_layout: None for a type without copies)."""
        self._layouts[topic] = layout

    def keeps(self, episode):
        return episode % self.every == 0

    # ---- messages --------------------------------------------------------------------------------
    def offer(self, message: Message, stamp: int | None | object = PUBLISHED) -> list[Message]:
        """What to write now, for one message (itself, a slice of it, nothing; maybe waiting ones).
        `stamp`: the step it belongs to (default its publish time, message[3]; None: unknown)."""
        topic, data = message[0], message[1]
        stamp = message[3] if stamp is PUBLISHED else stamp
        if topic in self.keep_topics:
            return [message]
        layout = self._layouts.get(topic)
        if layout is None:
            return self._offer_plain(message, stamp)
        observation = self.every > 1 and topic == self.episode_topic and layout.has(EPISODE_FIELD)
        try:
            batch = layout.read(data, upto="copy")
            if self.every == 1 and self._chosen[batch.copy].all():
                return [message]  # the copies alone decide, and all of them are chosen
            batch.finish()
            if observation:
                episode = batch.values(EPISODE_FIELD)
        except BatchError as err:
            self.unreadable += 1
            self.last_error = f"{topic}: {err}"
            return [message]
        if self.every == 1:
            return self._slice(message, batch, None)
        if observation and stamp is not None:
            return self._on_observation(message, batch, stamp, episode)
        if stamp is not None and stamp not in self._known and stamp > self._last_stamp:
            self._pending.append((stamp, message, batch))
            return []
        return self._slice(message, batch, self._episode_keeps(stamp, batch.copy))

    def expire(self, now_ns: int, older_than_ns: int) -> list[Message]:
        """Waiting messages received more than `older_than_ns` ago, decided by each copy's current
        episode (their Observation never came); all of them when older_than_ns < 0 (closing)."""
        out, still = [], []
        for waiting in self._pending:
            if older_than_ns < 0 or now_ns - waiting[1][2] > older_than_ns:
                out += self._decide(waiting[1], waiting[2], None)
            else:
                still.append(waiting)
        self._pending = still
        return out

    @property
    def waiting(self) -> int:
        return len(self._pending)

    # ---- inside --------------------------------------------------------------------------------------
    def _offer_plain(self, message: Message, stamp: int | None) -> list[Message]:
        """A topic without copies: whole, or by the lead copy's episode at its stamp."""
        if self.every == 1:
            return [message]
        if stamp is not None and stamp not in self._known and stamp > self._last_stamp:
            self._pending.append((stamp, message, None))
            return []
        return self._decide(message, None, stamp)

    def _on_observation(self, message: Message, batch: Batch, stamp: int,
                        episode: np.ndarray) -> list[Message]:
        keep = self.keeps(episode.astype(np.int64))
        self._known[stamp] = (batch.copy, keep)
        while len(self._known) > self.memory:
            self._known.popitem(last=False)
        self._current[batch.copy] = keep
        self._last_stamp = max(self._last_stamp, stamp)
        out = self._slice(message, batch, keep)
        still = []
        for waiting in self._pending:
            if waiting[0] <= stamp:
                out += self._decide(waiting[1], waiting[2], waiting[0])
            else:
                still.append(waiting)
        self._pending = still
        return out

    def _episode_keeps(self, stamp: int | None, copy: np.ndarray) -> np.ndarray:
        """(len(copy),) bool: each copy's episode at `stamp` kept (its current one where unknown)."""
        keep = self._current[copy]
        known = self._known.get(stamp) if stamp is not None else None
        if known is not None:
            known_copy, known_keep = known
            if len(known_copy) == len(copy) and (known_copy == copy).all():
                return known_keep
            at = np.minimum(np.searchsorted(known_copy, copy), len(known_copy) - 1)
            matched = known_copy[at] == copy
            keep = keep.copy()
            keep[matched] = known_keep[at[matched]]
        return keep

    def _decide(self, message: Message, batch: Batch | None, stamp: int | None) -> list[Message]:
        """A message whose episodes are now known (or never will be: stamp None = current ones)."""
        if batch is not None:
            return self._slice(message, batch, self._episode_keeps(stamp, batch.copy))
        if self._episode_keeps(stamp, np.array([self.lead]))[0]:
            return [message]
        self.dropped += 1
        return []

    def _slice(self, message: Message, batch: Batch, keep: np.ndarray | None) -> list[Message]:
        """The message with the copies that are chosen and whose episode is kept (None: every episode)."""
        keep = self._chosen[batch.copy] if keep is None else keep & self._chosen[batch.copy]
        rows = np.flatnonzero(keep)
        if not len(rows):
            self.dropped += 1
            return []
        if len(rows) == len(batch):
            return [message]
        self.sliced += 1
        topic, _, received, published = message
        return [(topic, batch.select(rows), received, published)]
