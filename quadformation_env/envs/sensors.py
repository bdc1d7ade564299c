"""The measurement model: noisy, decentralised observations built from the true state.

Compiled with numba like the physics. The noise is counter-based: sample ``c`` of swarm
``b`` draws its Gaussians from a hash of ``(key_b, c, k)``, where ``key_b`` is drawn from
the env's ``np_random`` at reset. A swarm's noise therefore depends only on its own seed and
sample count, never on the batch it runs in, which makes ``B`` swarms stepped together
bitwise equal to ``B`` single-swarm runs without a Python loop over the batch.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .. import obs_layout as ol
from ..dynamics.rigid_body import funnel_bounds

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_TWO53 = 1.0 / 9007199254740992.0  # 2**-53

NOISE_CHANNELS = 5
"""Gaussian triples per vehicle per sample: position, velocity, attitude, rate, target."""


@nb.njit(cache=True, inline="always")
def _splitmix64(z):
    z = z + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@nb.njit(cache=True)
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


@nb.njit(cache=True)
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
    g = np.empty(NOISE_CHANNELS * 3 * n)
    p = np.empty((n, 3))
    v = np.empty((n, 3))
    sp = noise[0] / np.sqrt(2.0)
    any_noise = noise[0] > 0 or noise[1] > 0 or noise[2] > 0 or noise[3] > 0 or noise[4] > 0
    for b in range(nb_):
        if any_noise:
            gaussians(keys[b], counters[b], g)
        else:
            g[:] = 0.0
        counters[b] += np.uint64(1)
        lo, up = funnel_bounds(t[b], funnel)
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
            th = np.sqrt(wx * wx + wy * wy + wz * wz)
            if th > 1e-12:
                a = np.sin(th) / th
                c = (1.0 - np.cos(th)) / (th * th)
            else:
                a, c = 1.0, 0.5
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
