"""The per-agent observation layout: the contract between the env's sensors and every agent.

This module has no imports beyond the standard library, so every layer (the expert in
``control/``, the envs in ``envs/``, the SB3 adapter) reads the same indices.

Agent ``i``'s observation is a flat float32 vector. All positions and velocities are in the
world frame W (ENU, z up, metres and m/s); body rates are in the body frame B (FLU, rad/s).
No absolute position is observed (the observation is translation invariant).

==========================  =====================  ==========================================
index range                 quantity               frame / units
==========================  =====================  ==========================================
``VEL`` 0:3                 own velocity v_i       W, m/s
``ROT`` 3:12                own attitude R_i       body-to-world, row-major, unitless
``OMEGA`` 12:15             own body rates Omega_i B, rad/s
``TARGET`` 15:18            p_T - p_i              W, m (the shared target measurement)
``TIME`` 18                 time since reset t     s
``FUNNEL`` 19:21            funnel bounds L(t),    m^2, bounds on l_ij = |p_i-p_j|^2 - d_ij^2
                            U(t)
``LEADER`` 21               1 for the leader       -
``NEIGHBOURS`` 22:22+8K     K neighbour slots      see below
``EXPERT`` last 4           expert's command       action units (residual modes only)
==========================  =====================  ==========================================

Each neighbour slot ``k`` (``K`` = the formation graph's maximum degree) holds 8 numbers at
``22 + 8k``: ``[mask, d_ij, p_j - p_i (3, W, m), v_j - v_i (3, W, m/s)]``. Slots are filled in
increasing neighbour index; unused slots are all zero (mask 0).
"""

from __future__ import annotations

VEL = slice(0, 3)
ROT = slice(3, 12)
OMEGA = slice(12, 15)
TARGET = slice(15, 18)
TIME = 18
FUNNEL_L = 19
FUNNEL_U = 20
LEADER = 21
NEIGHBOURS_START = 22
SLOT_SIZE = 8
# Offsets inside one neighbour slot.
SLOT_MASK = 0
SLOT_DIST = 1
SLOT_RELPOS = slice(2, 5)
SLOT_RELVEL = slice(5, 8)
EXPERT_SIZE = 4


def obs_dim(max_degree: int, with_expert: bool = False) -> int:
    """Length of one agent's observation vector for ``max_degree`` neighbour slots."""
    return NEIGHBOURS_START + SLOT_SIZE * max_degree + (EXPERT_SIZE if with_expert else 0)


def slot_start(k: int) -> int:
    """Index of the first number of neighbour slot ``k``."""
    return NEIGHBOURS_START + SLOT_SIZE * k
