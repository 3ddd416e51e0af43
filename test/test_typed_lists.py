"""piano_contract.typed_lists: numba typed Lists built by cached kernels, the same lists List.append makes
(the items themselves, not copies), without compiling the list's methods in every process."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numba
import numpy as np
import pytest
from numba.typed import List

from piano_contract.typed_lists import set_item, typed_list


@numba.njit(cache=False)
def _bump_and_draw(buffers, rngs):
    draws = np.empty(len(rngs))
    for i in range(len(buffers)):
        buffers[i][0] += i + 1
        draws[i] = rngs[i].random()
    return draws


def test_the_list_holds_the_items_themselves():
    """Writes through the list reach the arrays, draws advance the Python generators: as List.append's."""
    buffers = [np.zeros(3) for _ in range(4)]
    rngs = [np.random.default_rng(seed) for seed in range(4)]
    draws = _bump_and_draw(typed_list(buffers), typed_list(rngs))
    assert [b[0] for b in buffers] == [1.0, 2.0, 3.0, 4.0]
    again = [np.random.default_rng(seed) for seed in range(4)]
    assert draws.tolist() == [r.random() for r in again]  # the same stream as numpy's
    assert [r.random() for r in rngs] == [r.random() for r in again]  # and the generators moved on


def test_same_type_and_order_as_a_list_built_by_append():
    items = [np.arange(k, dtype=np.int64) for k in range(1, 6)]
    built = List()
    for item in items:
        built.append(item)
    ours = typed_list(iter(items))
    assert numba.typeof(ours) == numba.typeof(built)
    assert [a.tolist() for a in ours] == [a.tolist() for a in items]


def test_set_item_replaces_an_item_in_place():
    items = typed_list([np.zeros(2), np.zeros(2)])
    replacement = np.ones(2)
    set_item(items, 1, replacement)
    _bump_and_draw(items, typed_list([np.random.default_rng(0), np.random.default_rng(1)]))
    assert replacement.tolist() == [3.0, 1.0]  # the list holds the new array itself
    with pytest.raises(IndexError):
        set_item(items, 2, replacement)


def test_an_empty_list_is_refused_with_the_reason():
    with pytest.raises(ValueError, match="at least one item"):
        typed_list([])


def test_a_fresh_process_builds_lists_without_compiling_them():
    """The point of the module: numba's cache holds the list's code (a fresh process: no compilation, a
    few ms per list; `List.append` compiles 0.25-0.4 s per item type)."""
    script = textwrap.dedent("""
        import time, numpy as np, numba
        from piano_contract.typed_lists import set_item, typed_list
        typed_list([np.zeros(1)])  # numba's own start-up, and this module's cache
        start = time.perf_counter()
        for dtype in (np.float64, np.int64, np.bool_, np.uint8):
            typed_list([np.zeros(3, dtype=dtype), np.zeros(2, dtype=dtype)])
        rngs = typed_list([np.random.default_rng(0), np.random.default_rng(1)])
        set_item(rngs, 0, np.random.default_rng(2))
        print(time.perf_counter() - start)
    """)
    run = [sys.executable, "-c", script]
    subprocess.run(run, check=True, capture_output=True)  # fills numba's cache, if this tree's is empty
    seconds = float(subprocess.run(run, check=True, capture_output=True, text=True).stdout)
    assert seconds < 0.5, f"five typed lists took {seconds:.2f} s: compiled, not loaded from numba's cache"
