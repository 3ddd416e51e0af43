"""When a batch's kernel runs on numba's threads: the serial and parallel twins of a kernel, and the rule
that picks one (the fused training loops, the simulator's and the agents' batches of the node graph).

Threads are asked for, not numba's default of every core: a parallel step waits for its slowest thread
every step, so another busy process on one core made it 10x slower than the serial kernel
(docs/BENCHMARKS.md, "Training speed: fused loop"); on cores that are otherwise idle it pays, and the user
says so with NUMBA_NUM_THREADS.
"""

from __future__ import annotations

import os
import types

import numba

PARALLEL_FROM = 8  # copies from which a batch's kernel runs on numba's threads, when asked for


def asked_threads(environ=os.environ) -> int:
    """numba threads the user asked for with NUMBA_NUM_THREADS; 1 (the serial kernels) when unset."""
    try:
        return max(1, int(environ.get("NUMBA_NUM_THREADS", "1")))
    except ValueError:
        return 1  # numba itself refuses such a value when it starts its threads


THREADS = asked_threads()


def kernel_for(copies: int, serial, parallel):
    """The parallel variant when threads were asked for and there are enough copies to share out."""
    return parallel if THREADS > 1 and copies >= PARALLEL_FROM else serial


def compiled_twice(py_func, name: str):
    """(serial, parallel) numba functions of py_func, whose loops over copies are numba.prange (a plain
    range in the serial one). numba's cache names a function's file by its qualified name, so the
    parallel one gets a name of its own: with one name, whichever variant was compiled first would be
    loaded from the cache for both."""
    twin = types.FunctionType(py_func.__code__, py_func.__globals__, f"{name}_parallel", py_func.__defaults__,
                              py_func.__closure__)
    twin.__qualname__ = f"{name}_parallel"
    serial = numba.njit(cache=True, nogil=True)(py_func)
    return serial, numba.njit(cache=True, nogil=True, parallel=True)(twin)
