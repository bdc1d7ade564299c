"""Counter-based random numbers for the compiled kernels (sensor noise, gusts, dropout).

A draw is a pure function of ``(key, counter, index)``: a splitmix64 hash, so a swarm's
stream depends only on its own key (drawn from its generator at reset) and its own sample
count, never on the batch it runs in. That keeps ``B`` swarms stepped together bitwise equal
to ``B`` single-swarm runs without a Python loop over the batch.

Independent streams of one swarm use the same key xor-ed with a constant *salt*
(:data:`SALT_WIND`, :data:`SALT_DROPOUT`); the sensor noise uses the key itself.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_TWO53 = 1.0 / 9007199254740992.0  # 2**-53

SALT_WIND = np.uint64(0x5DEECE66D1B2C3A5)
"""Salt of the gust stream (``dynamics.wind``)."""
SALT_DROPOUT = np.uint64(0x2545F4914F6CDD1D)
"""Salt of the neighbour-dropout stream (``envs.sensors.degrade``)."""

__all__ = ["SALT_DROPOUT", "SALT_WIND", "gaussians", "sincos_turns", "uniforms"]


@nb.njit(cache=True, inline="always", error_model="numpy")
def _splitmix64(z):
    z = z + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


# Taylor coefficients of sin and cos to degree 17 and 16: on |x| <= pi/4 the first omitted
# terms are below 1e-18, so the polynomials are exact to rounding.
_S3, _S5, _S7, _S9, _S11, _S13, _S15, _S17 = ((-1) ** k / math.factorial(2 * k + 1) for k in range(1, 9))
_C2, _C4, _C6, _C8, _C10, _C12, _C14, _C16 = ((-1) ** k / math.factorial(2 * k) for k in range(1, 9))
_HALF_PI = math.pi / 2.0


@nb.njit(cache=True, inline="always", error_model="numpy")
def sincos_turns(u):
    """``(sin 2 pi u, cos 2 pi u)`` for ``u`` in ``[0, 1)``, without a library call.

    ``4 u`` is split exactly into a quadrant ``q`` and a remainder in ``[-1/2, 1/2]``; the
    remainder times ``pi/2`` goes through the Taylor polynomials, and the quadrant swaps and
    signs the pair. Within 2.3e-16 of the exact values (libm's ``sin(2 * pi * u)`` is within
    7e-16: its argument is rounded first), and about 2.5 times faster than ``sin`` and ``cos``.
    """
    v = 4.0 * u
    q = math.floor(v + 0.5)
    x = (v - q) * _HALF_PI
    x2 = x * x
    s = x + x * x2 * (_S3 + x2 * (_S5 + x2 * (_S7 + x2 * (_S9 + x2 * (_S11 + x2 * (_S13 + x2 * (_S15 + x2 * _S17)))))))
    c = 1.0 + x2 * (_C2 + x2 * (_C4 + x2 * (_C6 + x2 * (_C8 + x2 * (_C10 + x2 * (_C12 + x2 * (_C14 + x2 * _C16)))))))
    k = int(q) & 3
    odd = (k & 1) == 1
    sin_v = c if odd else s
    cos_v = s if odd else c
    return sin_v * (1.0 - 2.0 * ((k >> 1) & 1)), cos_v * (1.0 - 2.0 * (((k + 1) >> 1) & 1))


@nb.njit(cache=True, inline="always", error_model="numpy")
def _pair_uniforms(base, j):
    """Box-Muller pair ``j``'s uniforms: ``u1`` in (0, 1] (the radius), ``u2`` in [0, 1) (the angle)."""
    h1 = _splitmix64(base + np.uint64(4 * j + 1))
    h2 = _splitmix64(base + np.uint64(4 * j + 2))
    return (float(h1 >> np.uint64(11)) + 0.5) * _TWO53, float(h2 >> np.uint64(11)) * _TWO53


@nb.njit(cache=True, error_model="numpy")
def gaussians(key, counter, out):
    """Fill ``out`` (1-D float64) with independent N(0, 1) draws for ``(key, counter)``.

    Box-Muller on 53-bit uniforms from a splitmix64 hash of ``(key, counter, index)``; the
    angle's sine and cosine by :func:`sincos_turns`. Pair ``j`` fills ``out[2 j]`` and
    ``out[2 j + 1]`` (the last pair of an odd length only its first entry). The hashes, the
    radius and the angle are loops without calls (which the compiler vectorises), with only
    the logarithm, a library call, in a loop of its own; each number is the same, bit for
    bit, as with one loop over the pairs.
    """
    base = _splitmix64(key ^ _splitmix64(counter))
    m = out.shape[0]
    full = m // 2
    for j in range(full):
        out[2 * j], out[2 * j + 1] = _pair_uniforms(base, j)
    for j in range(full):
        out[2 * j] = np.log(out[2 * j])
    for j in range(full):
        r = np.sqrt(-2.0 * out[2 * j])
        sn, cs = sincos_turns(out[2 * j + 1])
        out[2 * j] = r * cs
        out[2 * j + 1] = r * sn
    if m > 2 * full:  # odd length: the first number of one more pair
        u1, u2 = _pair_uniforms(base, full)
        _, cs = sincos_turns(u2)
        out[m - 1] = np.sqrt(-2.0 * np.log(u1)) * cs


@nb.njit(cache=True, error_model="numpy")
def uniforms(key, counter, out):
    """Fill ``out`` (1-D float64) with independent U[0, 1) draws for ``(key, counter)``."""
    base = _splitmix64(key ^ _splitmix64(counter))
    for k in range(out.shape[0]):
        out[k] = float(_splitmix64(base + np.uint64(k + 1)) >> np.uint64(11)) * _TWO53
