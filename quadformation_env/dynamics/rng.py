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

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_TWO53 = 1.0 / 9007199254740992.0  # 2**-53

SALT_WIND = np.uint64(0x5DEECE66D1B2C3A5)
"""Salt of the gust stream (``dynamics.wind``)."""
SALT_DROPOUT = np.uint64(0x2545F4914F6CDD1D)
"""Salt of the neighbour-dropout stream (``envs.sensors.degrade``)."""

__all__ = ["SALT_DROPOUT", "SALT_WIND", "gaussians", "uniforms"]


@nb.njit(cache=True, inline="always", error_model="numpy")
def _splitmix64(z):
    z = z + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@nb.njit(cache=True, error_model="numpy")
def gaussians(key, counter, out):
    """Fill ``out`` (1-D float64) with independent N(0, 1) draws for ``(key, counter)``.

    Box-Muller on 53-bit uniforms from a splitmix64 hash of ``(key, counter, index)``.
    """
    base = _splitmix64(key ^ _splitmix64(counter))
    m = out.shape[0]
    for k in range(0, m, 2):
        h1 = _splitmix64(base + np.uint64(2 * k + 1))
        h2 = _splitmix64(base + np.uint64(2 * k + 2))
        u1 = (float(h1 >> np.uint64(11)) + 0.5) * _TWO53
        u2 = float(h2 >> np.uint64(11)) * _TWO53
        r = np.sqrt(-2.0 * np.log(u1))
        out[k] = r * np.cos(2.0 * np.pi * u2)
        if k + 1 < m:
            out[k + 1] = r * np.sin(2.0 * np.pi * u2)


@nb.njit(cache=True, error_model="numpy")
def uniforms(key, counter, out):
    """Fill ``out`` (1-D float64) with independent U[0, 1) draws for ``(key, counter)``."""
    base = _splitmix64(key ^ _splitmix64(counter))
    for k in range(out.shape[0]):
        out[k] = float(_splitmix64(base + np.uint64(k + 1)) >> np.uint64(11)) * _TWO53
