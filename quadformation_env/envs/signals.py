"""Per-agent constraint costs, margins and reward terms of one agent step (compiled).

Inputs are the integrator's worst values over the step (``dynamics.integrate``), evaluated on
the true state at every physics step; edge signals are charged to both endpoints.
"""

from __future__ import annotations

import numba as nb
import numpy as np

# Columns of ``cost`` and ``margin`` (the order of ``scenarios.CONSTRAINT_NAMES``).
C_COLLISION, C_CONNECTIVITY, C_FUNNEL, C_OVERTURN = 0, 1, 2, 3
REWARD_TERMS = ("formation", "target", "control", "cost", "alive", "termination")
"""The reward's terms, in the order of their columns (``info[f"reward_{term}"]``); they add up to
the reward. A term is its entry here, its weight in ``scenarios.RewardWeights`` and its line in
:func:`step_signals`."""
# Columns of ``terms``: the reward's terms, then the formation error.
R_FORMATION, R_TARGET, R_CONTROL, R_COST, R_ALIVE, R_TERMINATION = (
    REWARD_TERMS.index(k) for k in ("formation", "target", "control", "cost", "alive", "termination"))
FORMATION_ERROR = len(REWARD_TERMS)
N_TERMS = len(REWARD_TERMS) + 1
# Entries of ``weights`` (``FormationSim`` builds it from ``scenarios.RewardWeights``).
(W_FORMATION, W_TARGET, W_CONTROL, W_COST, W_ALIVE, W_FORMATION_SCALE, W_TARGET_SCALE, W_DT, W_PENALTY,
 W_TARGET_SHARE) = range(10)
# Columns of the step's signal block (``FormationSim.signal_keys``, ``StepResult.signals``):
# the total cost, the 4 costs, the 4 margins, the N_TERMS terms, then (residual modes) the
# safety layer's intervention flag and amount.
SIG_COST, SIG_COSTS, SIG_MARGINS, SIG_TERMS = 0, 1, 5, 9
SIG_SAFETY = SIG_TERMS + N_TERMS


ERROR_RANGE = 1000.0
"""An error penalty saturates at ``ERROR_RANGE`` times its scale (``scenarios.RewardWeights``)."""
_LOG_RANGE = np.log1p(ERROR_RANGE)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _saturate(x):
    """``min(log(1 + x) / log(1 + ERROR_RANGE), 1)`` for ``x >= 0`` (1 also for ``inf``)."""
    return min(np.log1p(x) / _LOG_RANGE, 1.0)


@nb.njit(cache=True, error_model="numpy")
def step_signals(x, min_pair, max_edge, funnel_m, min_b3z, status, edges, edge_d, thresholds, leader,
                 target_pos, actions, weights, cost, margin, terms, reward, icpt, cost_total, term_cols, reason):
    """Constraint signals, termination and reward of every agent (``scenarios.RewardWeights``).

    Args:
        x: ``(B, N, 13)`` true state after the step.
        min_pair, min_b3z: ``(B, N)``; max_edge, funnel_m: ``(B, E)``; status: ``(B,)``
            (from the integrator).
        edges: ``(E, 2)``; edge_d: ``(E,)`` desired distances, m.
        thresholds: ``(3,)`` ``(collision distance m, sensing range m, cos tilt limit)``.
        leader: Leader index. target_pos: ``(B, 3)`` target position after the step, m.
        actions: ``(B, N, A)`` the agents' (clipped) actions (``A`` = 4, or 3 in ``residual_velocity``).
        weights: ``(10,)`` indexed by ``W_*``: the rate weights (1/s), the two error scales (m),
            the agent step ``dt`` (s), the termination penalty ``P`` and the followers' share of
            the target term.
        cost: ``(B, N, 4)`` out, 0/1 per constraint (0 for a swarm with a numerical failure).
        margin: ``(B, N, 4)`` out, signed margins (positive = satisfied): m, m, m, unitless.
        terms: ``(B, N, N_TERMS)`` out: the reward's terms ``R_*`` (each already times ``dt``,
            the termination penalty once) and the formation error (mean incident |e_ij|, m).
        reward: ``(B, N)`` out, the sum of the terms. icpt: ``(B,)`` out: leader interception error, m.
        cost_total: ``(B, N)`` out: the sum of ``cost`` over the constraints.
        term_cols: ``(T,)`` int64 columns of the constraints that end an episode, by priority.
        reason: ``(B,)`` int64 out: index into ``core.TERMINATION_REASONS``: 0 running,
            ``1 + c`` the first of ``term_cols`` violated by any agent, ``5`` a non-finite
            state, ``6`` a diverged one (status codes 1, 2 of the integrator).
    """
    nb_, n = x.shape[0], x.shape[1]
    ne = edges.shape[0]
    d_c, r_c, cos_tilt = thresholds[0], thresholds[1], thresholds[2]
    dt = weights[W_DT]
    n_act = actions.shape[2]  # 4 in wrench/residual modes, 3 in residual_velocity
    deg = np.zeros(n)
    for e in range(ne):
        deg[edges[e, 0]] += 1.0
        deg[edges[e, 1]] += 1.0
    for b in range(nb_):
        for i in range(n):
            margin[b, i, C_COLLISION] = min(min_pair[b, i], 1e9) - d_c
            margin[b, i, C_CONNECTIVITY] = 1e9
            margin[b, i, C_FUNNEL] = 1e9
            # (b3_z <= 1; the extremes keep their start values, inf, when the first physics step failed)
            margin[b, i, C_OVERTURN] = min(min_b3z[b, i], 1.0) - cos_tilt
            terms[b, i, FORMATION_ERROR] = 0.0
        for e in range(ne):
            i, j = edges[e, 0], edges[e, 1]
            mc = r_c - max_edge[b, e]
            dx = x[b, i, 0] - x[b, j, 0]
            dy = x[b, i, 1] - x[b, j, 1]
            dz = x[b, i, 2] - x[b, j, 2]
            err = abs(np.sqrt(dx * dx + dy * dy + dz * dz) - edge_d[e])
            for k in (i, j):
                margin[b, k, C_CONNECTIVITY] = min(margin[b, k, C_CONNECTIVITY], mc)
                margin[b, k, C_FUNNEL] = min(margin[b, k, C_FUNNEL], funnel_m[b, e])
                terms[b, k, FORMATION_ERROR] += err / deg[k]
        tx = x[b, leader, 0] - target_pos[b, 0]
        ty = x[b, leader, 1] - target_pos[b, 1]
        tz = x[b, leader, 2] - target_pos[b, 2]
        icpt[b] = np.sqrt(tx * tx + ty * ty + tz * tz)
        ok = status[b] == 0
        for i in range(n):
            total = 0.0
            for c in range(4):
                hit = margin[b, i, c] <= 0.0 if c == C_OVERTURN else margin[b, i, c] < 0.0
                cost[b, i, c] = 1.0 if (hit and ok) else 0.0
                total += cost[b, i, c]
            cost_total[b, i] = total
        reason[b] = 0
        if status[b] == 1:
            reason[b] = 5
        elif status[b] == 2:
            reason[b] = 6
        else:
            for c in term_cols:
                hit = False
                for i in range(n):
                    hit = hit or cost[b, i, c] > 0.0
                if hit:
                    reason[b] = 1 + c
                    break
        target_rate = weights[W_TARGET] * _saturate(icpt[b] / weights[W_TARGET_SCALE])
        penalty = weights[W_PENALTY] if reason[b] != 0 else 0.0
        for i in range(n):
            a2 = 0.0
            for k in range(n_act):
                a2 += actions[b, i, k] * actions[b, i, k]
            terms[b, i, R_FORMATION] = -dt * weights[W_FORMATION] * _saturate(
                terms[b, i, FORMATION_ERROR] / weights[W_FORMATION_SCALE])
            terms[b, i, R_TARGET] = -dt * target_rate * (1.0 if i == leader else weights[W_TARGET_SHARE])
            terms[b, i, R_CONTROL] = -dt * weights[W_CONTROL] * a2 / n_act
            terms[b, i, R_COST] = -dt * weights[W_COST] * min(cost_total[b, i], 1.0)
            terms[b, i, R_ALIVE] = dt * weights[W_ALIVE]
            terms[b, i, R_TERMINATION] = -penalty
            r = 0.0
            for c in range(R_TERMINATION + 1):
                r += terms[b, i, c]
            reward[b, i] = r
