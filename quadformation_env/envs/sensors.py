"""The measurement model: noisy, decentralised observations built from the true state.

Compiled with numba like the physics. The noise is counter-based: sample ``c`` of swarm
``b`` draws its Gaussians from a hash of ``(key_b, c, k)``, where ``key_b`` is drawn from
the env's ``np_random`` at reset. A swarm's noise therefore depends only on its own seed and
sample count, never on the batch it runs in, which makes ``B`` swarms stepped together
bitwise equal to ``B`` single-swarm runs without a Python loop over the batch.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .. import obs_layout as ol
from ..dynamics.funnel import funnel_bounds
from ..dynamics.rng import SALT_DROPOUT, gaussian_rows, uniforms

__all__ = ["NOISE_CHANNELS", "MEASURED_END", "degrade", "observe"]

NOISE_CHANNELS = 5
"""Gaussian triples per vehicle per sample: position, velocity, attitude, rate, target."""


# sin(th) / th and (1 - cos th) / th^2 as series in th^2 (the terms to th^14: below 1e-16 of
# the result for th < 1/2, the attitude noise's range)
_SINC = tuple((-1) ** k / math.factorial(2 * k + 1) for k in range(8))
_COSC = tuple((-1) ** k / math.factorial(2 * k + 2) for k in range(8))


@nb.njit(cache=True, inline="always", error_model="numpy")
def _rodrigues_coefficients(th2):
    """``(sin th / th, (1 - cos th) / th^2)`` of ``th = sqrt(th2)``, the coefficients of the
    rotation ``Exp`` (Rodrigues); by their series below ``th = 1/2`` (no library call, and no
    cancellation in ``1 - cos th``), by ``sin`` and ``cos`` above."""
    if th2 < 0.25:
        a = _SINC[0] + th2 * (_SINC[1] + th2 * (_SINC[2] + th2 * (_SINC[3] + th2 * (_SINC[4] + th2 * (
            _SINC[5] + th2 * (_SINC[6] + th2 * _SINC[7]))))))
        c = _COSC[0] + th2 * (_COSC[1] + th2 * (_COSC[2] + th2 * (_COSC[3] + th2 * (_COSC[4] + th2 * (
            _COSC[5] + th2 * (_COSC[6] + th2 * _COSC[7]))))))
        return a, c
    th = np.sqrt(th2)
    return np.sin(th) / th, (1.0 - np.cos(th)) / th2


@nb.njit(cache=True, error_model="numpy")
def observe(x, target_pos, t, keys, counters, noise, slot_nbr, slot_d, leader, funnel, out):
    """Build every agent's observation (``obs_layout``) at one control sample.

    Args:
        x: ``(B, N, 13)`` true state (``dynamics.rigid_body`` layout).
        target_pos: ``(B, 3)`` true target position, m.
        t: ``(B,)`` time since reset, s.
        keys: ``(B,)`` uint64 noise keys. counters: ``(B,)`` uint64 sample counters,
            incremented here for every swarm.
        noise: ``(5,)`` stds ``(pos, vel, att, rate, target)`` (``SensorNoise``).
        slot_nbr: ``(N, K)`` int64 neighbour of each slot, -1 when empty.
        slot_d: ``(N, K)`` desired distance of each slot, m.
        leader: Leader index. funnel: ``(5,)`` funnel parameters.
        out: ``(B, N, D)`` float32 output, ``D >= obs_dim(K)``; trailing entries untouched.
    """
    nb_, n = x.shape[0], x.shape[1]
    kmax = slot_nbr.shape[1]
    p = np.empty((n, 3))
    v = np.empty((n, 3))
    sp = noise[0] / np.sqrt(2.0)
    any_noise = noise[0] > 0 or noise[1] > 0 or noise[2] > 0 or noise[3] > 0 or noise[4] > 0
    g_all = np.empty((nb_, NOISE_CHANNELS * 3 * n)) if any_noise else np.zeros((nb_, NOISE_CHANNELS * 3 * n))
    if any_noise:  # every swarm's draws of this sample at once (one vectorised pass)
        gaussian_rows(keys, counters, g_all)
    for b in range(nb_):
        g = g_all[b]
        counters[b] += np.uint64(1)
        lo, up, _, _ = funnel_bounds(funnel, t[b])
        for i in range(n):
            o = 15 * i
            for k in range(3):
                p[i, k] = x[b, i, k] + sp * g[o + k]
                v[i, k] = x[b, i, 3 + k] + noise[1] * g[o + 3 + k]
        for i in range(n):
            o = 15 * i
            row = out[b, i]
            qw, qx, qy, qz = x[b, i, 6], x[b, i, 7], x[b, i, 8], x[b, i, 9]
            r00 = 1 - 2 * (qy * qy + qz * qz)
            r01 = 2 * (qx * qy - qw * qz)
            r02 = 2 * (qx * qz + qw * qy)
            r10 = 2 * (qx * qy + qw * qz)
            r11 = 1 - 2 * (qx * qx + qz * qz)
            r12 = 2 * (qy * qz - qw * qx)
            r20 = 2 * (qx * qz - qw * qy)
            r21 = 2 * (qy * qz + qw * qx)
            r22 = 1 - 2 * (qx * qx + qy * qy)
            # R_meas = R Exp(att * n) (body-side perturbation, Rodrigues).
            wx, wy, wz = noise[2] * g[o + 6], noise[2] * g[o + 7], noise[2] * g[o + 8]
            a, c = _rodrigues_coefficients(wx * wx + wy * wy + wz * wz)
            e00 = 1 - c * (wy * wy + wz * wz)
            e01 = -a * wz + c * wx * wy
            e02 = a * wy + c * wx * wz
            e10 = a * wz + c * wx * wy
            e11 = 1 - c * (wx * wx + wz * wz)
            e12 = -a * wx + c * wy * wz
            e20 = -a * wy + c * wx * wz
            e21 = a * wx + c * wy * wz
            e22 = 1 - c * (wx * wx + wy * wy)
            row[3] = r00 * e00 + r01 * e10 + r02 * e20
            row[4] = r00 * e01 + r01 * e11 + r02 * e21
            row[5] = r00 * e02 + r01 * e12 + r02 * e22
            row[6] = r10 * e00 + r11 * e10 + r12 * e20
            row[7] = r10 * e01 + r11 * e11 + r12 * e21
            row[8] = r10 * e02 + r11 * e12 + r12 * e22
            row[9] = r20 * e00 + r21 * e10 + r22 * e20
            row[10] = r20 * e01 + r21 * e11 + r22 * e21
            row[11] = r20 * e02 + r21 * e12 + r22 * e22
            for k in range(3):
                row[k] = v[i, k]
                row[12 + k] = x[b, i, 10 + k] + noise[3] * g[o + 9 + k]
                row[15 + k] = target_pos[b, k] - x[b, i, k] + noise[4] * g[o + 12 + k]
            row[ol.TIME] = t[b]
            row[ol.FUNNEL_L] = lo
            row[ol.FUNNEL_U] = up
            row[ol.LEADER] = 1.0 if i == leader else 0.0
            for s in range(kmax):
                base = ol.NEIGHBOURS_START + ol.SLOT_SIZE * s
                j = slot_nbr[i, s]
                if j < 0:
                    for k in range(ol.SLOT_SIZE):
                        row[base + k] = 0.0
                    continue
                row[base] = 1.0
                row[base + 1] = slot_d[i, s]
                for k in range(3):
                    row[base + 2 + k] = p[j, k] - p[i, k]
                    row[base + 5 + k] = v[j, k] - v[i, k]


MEASURED_END = ol.TARGET.stop
"""Columns ``[0, MEASURED_END)`` (own velocity, attitude, rates, target) and the neighbour
slots are measurements, delayed by :func:`degrade`; time, funnel bounds and the leader flag
are the agent's own clock and configuration and are never delayed."""


@nb.njit(cache=True, error_model="numpy")
def degrade(obs, rows, fill, ring, pos, keys, counters, dropout, n_slots):
    """Measurement delay and neighbour dropout, applied in place to the observation rows.

    Delay (``ring.shape[1] = D > 0`` control samples): the measured columns of sample ``k``
    are those of sample ``k - D``. A ring buffer per swarm holds the last ``D`` measured
    rows; a swarm with ``fill[b]`` (set at reset) has its ring filled with the current
    measurement, so the first ``D`` samples of an episode repeat the measurement of
    ``t = 0``.

    Dropout (``dropout = p > 0``): every occupied neighbour slot of every agent is dropped
    independently with probability ``p`` at every sample (after the delay): its mask and
    its 7 numbers are set to 0, exactly like an empty slot. The Bernoulli draws come from
    the swarm's counter-based stream (key xor ``SALT_DROPOUT``, the sample counter).

    Args:
        obs: ``(B, N, D_obs)`` float32 observations, modified in place.
        rows: ``(B,)`` bool, the swarms to process. fill: ``(B,)`` bool, see above.
        ring: ``(B, D, N, MEASURED_END + 8 K)`` float32 ring buffer. pos: ``(B,)`` int64
            ring positions (advanced here).
        keys, counters: ``(B,)`` uint64 noise keys and sample counters (read only).
        dropout: probability in ``[0, 1)``. n_slots: ``K``.
    """
    nb_, n = obs.shape[0], obs.shape[1]
    depth = ring.shape[1]
    width = MEASURED_END + ol.SLOT_SIZE * n_slots
    u = np.empty(n * n_slots)
    tmp = np.empty(width, dtype=np.float32)
    for b in range(nb_):
        if not rows[b]:
            continue
        if depth > 0:
            p = pos[b]
            for i in range(n):
                for c in range(MEASURED_END):
                    tmp[c] = obs[b, i, c]
                for c in range(ol.SLOT_SIZE * n_slots):
                    tmp[MEASURED_END + c] = obs[b, i, ol.NEIGHBOURS_START + c]
                if fill[b]:
                    for k in range(depth):
                        ring[b, k, i, :] = tmp
                for c in range(MEASURED_END):
                    obs[b, i, c] = ring[b, p, i, c]
                for c in range(ol.SLOT_SIZE * n_slots):
                    obs[b, i, ol.NEIGHBOURS_START + c] = ring[b, p, i, MEASURED_END + c]
                ring[b, p, i, :] = tmp
            pos[b] = (p + 1) % depth
        if dropout > 0.0:
            uniforms(keys[b] ^ SALT_DROPOUT, counters[b], u)
            for i in range(n):
                for s in range(n_slots):
                    base = ol.NEIGHBOURS_START + ol.SLOT_SIZE * s
                    if obs[b, i, base + ol.SLOT_MASK] > 0.5 and u[i * n_slots + s] < dropout:
                        for c in range(ol.SLOT_SIZE):
                            obs[b, i, base + c] = 0.0
