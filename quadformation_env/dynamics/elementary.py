"""Elementary functions for the compiled kernels, without library calls.

A loop that calls libm's ``log``, ``sin`` or ``cos`` runs one call per element; these are
plain arithmetic on the float's bits and polynomials, without branches, so a loop over them
vectorises. Each is within about 1 ulp of libm's result (the tests compare them over their
ranges), not bit for bit the same.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from llvmlite import ir
from numba import types
from numba.core.extending import intrinsic

__all__ = ["SINCOS_RADIANS_MAX", "log_normal", "sincos_radians", "sincos_turns"]


@intrinsic
def _f64_bits(typingctx, x):
    """The IEEE-754 bits of a float64 as an int64 (a register move)."""
    if x != types.float64:
        return None
    return types.int64(types.float64), lambda context, builder, sig, args: builder.bitcast(args[0], ir.IntType(64))


@intrinsic
def _bits_f64(typingctx, i):
    """The float64 whose IEEE-754 bits are the int64 ``i``."""
    if i != types.int64:
        return None
    return types.float64(types.int64), lambda context, builder, sig, args: builder.bitcast(args[0], ir.DoubleType())


_MANTISSA = np.int64((1 << 52) - 1)
_EXP_ONE = np.int64(1023 << 52)
_SQRT2 = math.sqrt(2.0)
# ln 2 = _LN2_HI + _LN2_LO, _LN2_HI with 21 significant bits (so that e * _LN2_HI is exact)
_LN2_HI = 0.6931467056274414
_LN2_LO = 4.7493250390316726e-07
# 2 atanh(s) = 2 s + s (_A1 z + _A2 z^2 + ...), z = s^2, to z^11: with |s| <= 0.1716 the first
# omitted term is below 1e-18 of the result
_A1, _A2, _A3, _A4, _A5, _A6, _A7, _A8, _A9, _A10, _A11 = (2.0 / (2 * k + 1) for k in range(1, 12))


@nb.njit(cache=True, inline="always", error_model="numpy")
def log_normal(x):
    """``ln x`` for a positive, normal float64 (no check: zero, subnormals, inf and NaN give garbage).

    ``x = 2^e m`` with ``m`` in ``[sqrt(1/2), sqrt(2))`` from the bits; ``ln m = 2 atanh(s)``,
    ``s = (m - 1) / (m + 1)``, by its series; ``ln x = e ln 2 + ln m`` with ``ln 2`` in two
    parts. Within 2 ulp of libm's ``log`` (1 ulp on the uniforms of ``rng.gaussians``).
    """
    bits = _f64_bits(x)
    e = (bits >> 52) - 1023
    m = _bits_f64((bits & _MANTISSA) | _EXP_ONE)  # in [1, 2)
    big = m > _SQRT2
    m = 0.5 * m if big else m
    e = e + 1 if big else e
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    r = z * (_A1 + z * (_A2 + z * (_A3 + z * (_A4 + z * (_A5 + z * (_A6 + z * (_A7 + z * (_A8 + z * (_A9 + z * (
        _A10 + z * _A11))))))))))
    ef = float(e)
    return ef * _LN2_HI + ((2.0 * s + s * r) + ef * _LN2_LO)


# Taylor coefficients of sin and cos to degree 17 and 16: on |x| <= pi/4 the first omitted
# terms are below 1e-18, so the polynomials are exact to rounding.
_S3, _S5, _S7, _S9, _S11, _S13, _S15, _S17 = ((-1) ** k / math.factorial(2 * k + 1) for k in range(1, 9))
_C2, _C4, _C6, _C8, _C10, _C12, _C14, _C16 = ((-1) ** k / math.factorial(2 * k) for k in range(1, 9))
_HALF_PI = math.pi / 2.0


@nb.njit(cache=True, inline="always", error_model="numpy")
def _sincos_quadrant(x, q):
    """``(sin, cos)`` of ``x + q pi/2`` for ``x`` in ``[-pi/4, pi/4]`` and an integer-valued
    float ``q``: the Taylor polynomials, then the quadrant swaps and signs the pair."""
    x2 = x * x
    s = x + x * x2 * (_S3 + x2 * (_S5 + x2 * (_S7 + x2 * (_S9 + x2 * (_S11 + x2 * (_S13 + x2 * (_S15 + x2 * _S17)))))))
    c = 1.0 + x2 * (_C2 + x2 * (_C4 + x2 * (_C6 + x2 * (_C8 + x2 * (_C10 + x2 * (_C12 + x2 * (_C14 + x2 * _C16)))))))
    k = int(q) & 3
    odd = (k & 1) == 1
    sin_v = c if odd else s
    cos_v = s if odd else c
    return sin_v * (1.0 - 2.0 * ((k >> 1) & 1)), cos_v * (1.0 - 2.0 * (((k + 1) >> 1) & 1))


@nb.njit(cache=True, inline="always", error_model="numpy")
def sincos_turns(u):
    """``(sin 2 pi u, cos 2 pi u)`` for ``u`` in ``[0, 1)``.

    ``4 u`` is split exactly into a quadrant ``q`` and a remainder in ``[-1/2, 1/2]``; the
    remainder times ``pi/2`` goes through the Taylor polynomials, and the quadrant swaps and
    signs the pair. Within 2.3e-16 of the exact values (libm's ``sin(2 * pi * u)`` is within
    7e-16: its argument is rounded first), and about 2.5 times faster than ``sin`` and ``cos``.
    """
    v = 4.0 * u
    q = math.floor(v + 0.5)
    return _sincos_quadrant((v - q) * _HALF_PI, q)


# pi/2 = _P1 + _P2 + _P3 (Cody and Waite): _P1 and _P2 with 33 significant bits, so that
# q * _P1 and q * _P2 are exact for |q| < 2^20
_P1, _P2, _P3 = 1.5707963267341256, 6.077100506303966e-11, 2.0222662487959506e-21
_TWO_OVER_PI = 0.6366197723675814
SINCOS_RADIANS_MAX = 1.0e6
"""Largest ``|x|`` (rad) for which :func:`sincos_radians` holds its accuracy (its reduction's range)."""


@nb.njit(cache=True, inline="always", error_model="numpy")
def sincos_radians(x):
    """``(sin x, cos x)`` for ``|x| <= SINCOS_RADIANS_MAX``.

    ``x = q pi/2 + r`` with ``q`` the nearest integer to ``2 x / pi`` and ``r`` by a three-part
    ``pi/2``, then the polynomials of :func:`sincos_turns` on ``|r| <= pi/4``. Within about
    1 ulp of libm's. Outside the range use ``np.sin`` and ``np.cos``.
    """
    q = math.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - q * _P1) - q * _P2) - q * _P3
    return _sincos_quadrant(r, q)

