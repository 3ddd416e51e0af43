"""numba typed Lists built by cached kernels, for the batches' and the fused loops' per-copy objects
(each copy's generator, each copy's buffers).

Built from Python (`List()`, then `.append` of each item; `items[i] = x` likewise), a typed List
compiles its methods for each item type in every process, and numba does not cache that code: 0.25-0.4 s
per type here, about 2.5 s for the fused planner's 14 lists at the first episode of every `piano train
--training-agent planner`, and part of each agent node's start-up. Built by the kernels below
(cache=True), the list's code comes from numba's cache with them: a few milliseconds per list. The list
is the same: it holds the items themselves (an array's data, a generator's state), as `List.append` would.
"""

from __future__ import annotations

from collections.abc import Iterable

import numba
from numba.typed import List


@numba.njit(cache=True, nogil=True)
def _list_of(item):
    items = List()
    items.append(item)
    return items


@numba.njit(cache=True, nogil=True)
def _append(items, item):
    items.append(item)


def typed_list(items: Iterable) -> List:
    """A numba typed List of the items (all of one numba type), in order; ValueError when there are none
    (an empty list has no item type)."""
    iterator = iter(items)
    try:
        first = next(iterator)
    except StopIteration:
        raise ValueError("typed_list needs at least one item: an empty list has no item type") from None
    out = _list_of(first)
    for item in iterator:
        _append(out, item)
    return out


@numba.njit(cache=True, nogil=True)
def set_item(items, index, item):
    """items[index] = item, as a cached kernel (List.__setitem__ from Python compiles in every process;
    so does len(items)); IndexError outside the list, as there."""
    items[index] = item
