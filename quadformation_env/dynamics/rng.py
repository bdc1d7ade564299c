"""Counter-based random numbers for the compiled kernels (sensor noise, gusts, dropout).

A draw is a pure function of ``(key, counter, index)``: a splitmix64 hash, so a swarm's
stream depends only on its own key (drawn from its generator at reset) and its own sample
count, never on the batch it runs in. That keeps ``B`` swarms stepped together bitwise equal
to ``B`` single-swarm runs without a Python loop over the batch.

Independent streams of one swarm use the same key xor-ed with a constant *salt*
(:data:`SALT_WIND`, :data:`SALT_DROPOUT`); the sensor noise uses the key itself.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .elementary import log_normal, sincos_turns

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_TWO53 = 1.0 / 9007199254740992.0  # 2**-53

SALT_WIND = np.uint64(0x5DEECE66D1B2C3A5)
"""Salt of the gust stream (``dynamics.wind``)."""
SALT_DROPOUT = np.uint64(0x2545F4914F6CDD1D)
"""Salt of the neighbour-dropout stream (``envs.sensors.degrade``)."""

__all__ = ["SALT_DROPOUT", "SALT_WIND", "gaussian_rows", "gaussians", "sincos_turns", "uniforms"]


@nb.njit(cache=True, inline="always", error_model="numpy")
def _splitmix64(z):
    z = z + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@nb.njit(cache=True, inline="always", error_model="numpy")
def _pair_uniforms(base, j):
    """Box-Muller pair ``j``'s uniforms: ``u1`` in (0, 1] (the radius), ``u2`` in [0, 1) (the angle)."""
    h1 = _splitmix64(base + np.uint64(4 * j + 1))
    h2 = _splitmix64(base + np.uint64(4 * j + 2))
    return (float(h1 >> np.uint64(11)) + 0.5) * _TWO53, float(h2 >> np.uint64(11)) * _TWO53


@nb.njit(cache=True, error_model="numpy")
def gaussians(key, counter, out):
    """Fill ``out`` (1-D contiguous float64) with independent N(0, 1) draws for ``(key, counter)``.

    Box-Muller on 53-bit uniforms from a splitmix64 hash of ``(key, counter, index)``: pair
    ``j`` fills ``out[2 j]`` and ``out[2 j + 1]`` (the last pair of an odd length only its
    first entry). :func:`gaussian_rows` with one row.
    """
    keys = np.empty(1, dtype=np.uint64)
    counters = np.empty(1, dtype=np.uint64)
    keys[0], counters[0] = key, counter
    gaussian_rows(keys, counters, out.reshape((1, out.shape[0])))


@nb.njit(cache=True, error_model="numpy")
def gaussian_rows(keys, counters, out):
    """``out[b]`` = the draws of :func:`gaussians` for ``(keys[b], counters[b])``, every row of
    ``out`` ``(B, m)`` float64 at once.

    The hashes and uniforms (one loop per row), then the logarithms (:func:`log_normal`),
    then radius and angle (:func:`sincos_turns`), each over the pairs of all rows together:
    loops without calls, which the compiler vectorises, and long enough for it to pay (3.5
    instead of 5.9 ns a draw for 45 draws a row). The pairs' two uniforms live in two arrays,
    so that those loops read and write with unit stride (3.1 against 4.8 ns a draw, measured
    for 64 rows of 45). Each number is the same, bit for bit, as with one loop over the pairs
    of one row.
    """
    nb_, m = out.shape
    pairs = (m + 1) // 2  # an odd length's last pair gives only its first number
    u1 = np.empty(pairs * nb_)  # radius uniform, then log, then the first number of the pair
    u2 = np.empty(pairs * nb_)  # angle uniform, then the second number
    for b in range(nb_):
        base = _splitmix64(keys[b] ^ _splitmix64(counters[b]))
        o = pairs * b
        for j in range(pairs):
            u1[o + j], u2[o + j] = _pair_uniforms(base, j)
    for p in range(pairs * nb_):
        u1[p] = log_normal(u1[p])
    for p in range(pairs * nb_):
        r = np.sqrt(-2.0 * u1[p])
        sn, cs = sincos_turns(u2[p])
        u1[p] = r * cs
        u2[p] = r * sn
    half = m // 2
    for b in range(nb_):
        o = pairs * b
        for j in range(half):
            out[b, 2 * j] = u1[o + j]
            out[b, 2 * j + 1] = u2[o + j]
        if m % 2:
            out[b, m - 1] = u1[o + pairs - 1]


@nb.njit(cache=True, error_model="numpy")
def uniforms(key, counter, out):
    """Fill ``out`` (1-D float64) with independent U[0, 1) draws for ``(key, counter)``."""
    base = _splitmix64(key ^ _splitmix64(counter))
    for k in range(out.shape[0]):
        out[k] = float(_splitmix64(base + np.uint64(k + 1)) >> np.uint64(11)) * _TWO53
