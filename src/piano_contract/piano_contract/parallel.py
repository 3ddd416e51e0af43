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
from numba.core import cgutils
from numba.core import types as nbtypes
from numba.core.extending import intrinsic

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


# -- two tasks handing work over: atomic loads and stores of an int64 array's items --------------------
# numba has no atomics on the CPU; a task waiting on an item another thread writes needs a load the
# compiler cannot hoist out of its loop, and writes before a release seen by the other thread after its
# acquire. These are LLVM's atomic instructions (acquire, release, compare-and-swap).


def _item_pointer(context, builder, array_type, array, index):
    return cgutils.get_item_pointer(context, builder, array_type, context.make_array(array_type)(
        context, builder, array), [index])


@intrinsic
def load_acquire(typingctx, array, index):
    """array[index], read with acquire ordering (what was written before its release is seen after)."""
    def codegen(context, builder, signature, args):
        pointer = _item_pointer(context, builder, signature.args[0], args[0], args[1])
        return builder.load_atomic(pointer, "acquire", 8)
    return array.dtype(array, index), codegen


@intrinsic
def store_release(typingctx, array, index, value):
    """array[index] = value, with release ordering."""
    def codegen(context, builder, signature, args):
        pointer = _item_pointer(context, builder, signature.args[0], args[0], args[1])
        builder.store_atomic(context.cast(builder, args[2], signature.args[2], signature.args[0].dtype),
                             pointer, "release", 8)
        return context.get_dummy_value()
    return nbtypes.void(array, index, value), codegen


@intrinsic
def compare_swap(typingctx, array, index, expected, new):
    """If array[index] == expected, set it to new, atomically; whether it did."""
    def codegen(context, builder, signature, args):
        dtype = signature.args[0].dtype
        pointer = _item_pointer(context, builder, signature.args[0], args[0], args[1])
        out = builder.cmpxchg(pointer, context.cast(builder, args[2], signature.args[2], dtype),
                              context.cast(builder, args[3], signature.args[3], dtype), "acq_rel", "acquire")
        return builder.extract_value(out, 1)
    return nbtypes.boolean(array, index, expected, new), codegen
