"""One finiteness test for the compiled kernels' guards."""

from __future__ import annotations

import numba as nb

__all__ = ["all_finite"]


@nb.njit(cache=True, inline="always", error_model="numpy")
def all_finite(a, start, stop):
    """Whether ``a[start:stop]`` (1-D, float) is finite throughout.

    ``0 * v`` is 0 for a finite ``v`` and NaN for an infinite or NaN one, so the sum of the
    products is 0 exactly when every entry is finite: one comparison instead of a branch per
    entry. Four partial sums keep the additions from waiting on one another.
    """
    s0 = s1 = s2 = s3 = 0.0
    k = start
    while k + 4 <= stop:
        s0 += a[k] * 0.0
        s1 += a[k + 1] * 0.0
        s2 += a[k + 2] * 0.0
        s3 += a[k + 3] * 0.0
        k += 4
    while k < stop:
        s0 += a[k] * 0.0
        k += 1
    return (s0 + s1) + (s2 + s3) == 0.0
