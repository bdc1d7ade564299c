"""Borrowed arrays: views that the compiled kernels pass around without reference counting.

Every array value numba creates or passes (a view ``a[b, i]``, an argument a function keeps)
increments and later decrements the owner's reference count with an atomic instruction.
Numba's pruning pass removes most of these pairs, but not in large functions: the expert's
per-vehicle law took about 30 pairs per vehicle and control sample, 10 % of the closed
loop's time. :func:`borrow` returns the same array (same data, shape and strides) with no
owner attached; a view of a borrowed array is borrowed too, and its reference-count
operations are null checks.

Only borrow an array that something else keeps alive for as long as the borrowed one is
used: an argument of the calling kernel (its caller holds the reference until the call
returns), or an array the kernel allocates itself only as an argument of the call that uses
it (``f(borrow(work))``: the owner is alive for that call; numba may free it after its last
use, so ``w = borrow(work)`` kept for later is not safe). Never let a borrowed array escape
the call (return or store it).
"""

from __future__ import annotations

from numba import types
from numba.core.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array

__all__ = ["borrow"]


@intrinsic
def borrow(typingctx, a):
    """``a`` (any numba array) without its owner: see the module docstring for when this is safe."""
    if not isinstance(a, types.Array):
        return None

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, value=args[0])
        out = make_array(sig.return_type)(context, builder)
        populate_array(out, data=src.data, shape=src.shape, strides=src.strides, itemsize=src.itemsize,
                       meminfo=None, parent=None)
        return out._getvalue()

    return a(a), codegen
