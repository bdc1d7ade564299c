"""A classical baseline: gradient distance-formation control with a geometric attitude loop.

No barrier, no funnel, no disturbance observer: the textbook structure the paper's expert
improves on, for comparisons under the same constraints.

Per vehicle ``i`` (ENU world, FLU body), from its own observation row only:

* **Formation (outer) loop**, the unconstrained rigidity gradient law of Cai and de Queiroz
  (``docs/controller.md`` §0): ``v_d = -k_f sum_{j in N_i} l_ij (p_i - p_j) + v_T_hat``, saturated at
  ``v_max``, plus ``k_T (p_T - p_i)`` for the leader. ``v_T_hat`` is a first-order low-pass of
  the finite-difference target velocity ``(s_k - s_{k-1}) / dt + v_i`` with time constant
  ``tau_T``, where ``s = p_T - p_i`` is the measured target offset.
* **Thrust**: ``F = m (k_v (v_d - v) + g e3)``, tilted at most ``theta_max``;
  ``f = F . b3`` clipped to ``[0, f_max]``, desired thrust axis ``b3_d = F / |F|``.
* **Geometric attitude loop** (Lee, Leok and McClamroch, "Geometric tracking control of a
  quadrotor UAV on SE(3)", CDC 2010): ``R_d = [b1_d, b3_d x b1_d, b3_d]`` with heading
  ``psi_d = 0``; ``e_R = 1/2 vee(R_d^T R - R^T R_d)``, ``tau = -k_R e_R - k_Om Omega + Omega x J Omega``,
  ``k_R = J w_n^2``, ``k_Om = 2 zeta J w_n`` (per axis), clipped to ``tau_max``.

Batched over ``(B, N)`` with numpy; it runs through the env's action space like any agent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import obs_layout as ol
from .._validate import NON_NEGATIVE, POSITIVE, Real, check_fields
from ..dynamics.vehicle import GRAVITY, wrench_to_action
from .policy import MAX_EXPERT_DT, SwarmPolicy, checked_observations, core_of


@dataclass(frozen=True)
class GradientGains:
    """Gains of :class:`GradientFormationPolicy` (SI units)."""

    k_f: float = 0.5
    """Rigidity-gradient gain, 1/(m^2 s)."""
    v_max: float = 2.0
    """Saturation of the formation velocity, m/s."""
    k_T: float = 0.5
    """Leader interception gain, 1/s."""
    tau_T: float = 0.5
    """Time constant of the target-velocity low-pass, s."""
    k_v: float = 2.0
    """Velocity-loop gain, 1/s."""
    theta_max_deg: float = 60.0
    """Tilt limit of the thrust vector, degrees."""
    w_n: float = 12.0
    """Attitude-loop natural frequency, rad/s."""
    zeta: float = 0.9
    """Attitude-loop damping ratio."""

    def __post_init__(self) -> None:
        check_fields(self, **dict.fromkeys(("k_f", "v_max", "tau_T", "k_v", "w_n", "zeta"), POSITIVE),
                     k_T=NON_NEGATIVE, theta_max_deg=Real(0.0, 90.0, lo_open=True, hi_open=True))


def neighbour_slots(o: np.ndarray, max_degree: int):
    """The neighbour slots of observations ``o`` ``(..., D)`` (``obs_layout``): for each slot, its
    mask and desired distance ``d_ij`` (``(..., 1)``, m) and ``p_j - p_i``, ``v_j - v_i``
    (``(..., 3)``, world frame, m and m/s)."""
    for k in range(max_degree):
        slot = o[..., ol.slot_start(k) : ol.slot_start(k) + ol.SLOT_SIZE]
        yield slot[..., ol.SLOT_MASK, None], slot[..., ol.SLOT_DIST, None], slot[..., ol.SLOT_RELPOS], \
            slot[..., ol.SLOT_RELVEL]


class GradientFormationPolicy(SwarmPolicy):
    """The classical baseline as a policy (same interface as ``ExpertPolicy``).

    Args:
        env: A ``parallel_env()`` or ``vector_env()`` in ``wrench`` mode with an agent step of
            at most 5 ms (the attitude loop is a sampled-data loop too).
        gains: :class:`GradientGains`.
    """

    def __init__(self, env, gains: GradientGains | None = None) -> None:
        core = core_of(env)
        if core.action_mode != "wrench":
            raise ValueError("GradientFormationPolicy acts in action_mode='wrench' only")
        if core.agent_dt > MAX_EXPERT_DT * (1 + 1e-9):
            raise ValueError(f"GradientFormationPolicy needs an agent step <= {MAX_EXPERT_DT} s, got {core.agent_dt}")
        self.core = core
        self.gains = GradientGains() if gains is None else gains
        self.agents = [f"quad_{i}" for i in range(core.n)]
        p = core.params
        self.mass, self.inertia = p["mass"], p["inertia"]
        self.f_max, self.tau_max = p["f_max"], p["tau_max"]
        jd = np.diagonal(self.inertia, axis1=-2, axis2=-1)
        g = self.gains
        self.k_r = jd * g.w_n**2
        self.k_om = 2.0 * g.zeta * g.w_n * jd
        shape = (core.num_swarms, core.n)
        self.prev_s = np.zeros(shape + (3,))
        self.vt_hat = np.zeros(shape + (3,))
        self.fresh = np.ones(core.num_swarms, dtype=bool)

    def reset(self) -> None:
        self.fresh[:] = True

    def act(self, obs: np.ndarray) -> np.ndarray:
        """``(B, N, D)`` observations -> ``(B, N, 4)`` float32 actions."""
        o = checked_observations(obs, self.core).astype(np.float64)
        g, dt = self.gains, self.core.agent_dt
        v = o[..., ol.VEL]
        r = o[..., ol.ROT].reshape(o.shape[:2] + (3, 3))
        om = o[..., ol.OMEGA]
        s = o[..., ol.TARGET]
        fresh = (o[:, 0, ol.TIME] == 0.0) | self.fresh
        self.fresh[:] = False
        self.prev_s[fresh] = s[fresh]
        self.vt_hat[fresh] = 0.0
        # Target-velocity low-pass of the finite difference.
        raw = (s - self.prev_s) / dt + v
        self.vt_hat += (dt / (g.tau_T + dt)) * (raw - self.vt_hat)
        self.prev_s = s.copy()
        # Rigidity gradient from the neighbour slots (p_tilde = p_i - p_j = -relpos).
        grad = np.zeros_like(v)
        for mask, d, rel, _ in neighbour_slots(o, self.core.max_degree):
            pt = -rel
            ell = (pt * pt).sum(-1, keepdims=True) - d * d
            grad += mask * ell * pt
        vd = -g.k_f * grad
        nrm = np.linalg.norm(vd, axis=-1, keepdims=True)
        vd *= np.minimum(1.0, g.v_max / np.maximum(nrm, 1e-12))
        vd += self.vt_hat + g.k_T * o[..., ol.LEADER][..., None] * s
        # Thrust vector with a tilt limit.
        m = self.mass[..., None]
        force = m * (g.k_v * (vd - v))
        force[..., 2] += self.mass * GRAVITY
        force[..., 2] = np.maximum(force[..., 2], 0.1 * self.mass * GRAVITY)
        h = np.linalg.norm(force[..., :2], axis=-1, keepdims=True)
        hmax = force[..., 2:3] * np.tan(np.radians(g.theta_max_deg))
        force[..., :2] *= np.minimum(1.0, hmax / np.maximum(h, 1e-12))
        b3d = force / np.linalg.norm(force, axis=-1, keepdims=True)
        f = np.clip((force * r[..., :, 2]).sum(-1), 0.0, self.f_max)
        # Geometric attitude loop, heading psi_d = 0.
        b1c = np.broadcast_to(np.array([1.0, 0.0, 0.0]), b3d.shape)
        b2d = np.cross(b3d, b1c)
        b2d /= np.maximum(np.linalg.norm(b2d, axis=-1, keepdims=True), 1e-12)
        b1d = np.cross(b2d, b3d)
        rd = np.stack([b1d, b2d, b3d], axis=-1)
        e_mat = np.swapaxes(rd, -1, -2) @ r - np.swapaxes(r, -1, -2) @ rd
        e_r = 0.5 * np.stack([e_mat[..., 2, 1], e_mat[..., 0, 2], e_mat[..., 1, 0]], -1)
        jw = (self.inertia @ om[..., None])[..., 0]
        tau = -self.k_r * e_r - self.k_om * om + np.cross(om, jw)
        tau = np.clip(tau, -self.tau_max, self.tau_max)
        wrench = np.concatenate([f[..., None], tau], -1)
        return np.clip(wrench_to_action(wrench, self.f_max, self.tau_max), -1, 1).astype(np.float32)


@dataclass(frozen=True)
class VelocityLawGains:
    """Gains of :class:`VelocityFormationPolicy` (SI units)."""

    k_T: float = 1.5
    """Leader interception gain, 1/s."""
    k_f: float = 2.0
    """Follower distance gain, 1/s."""

    def __post_init__(self) -> None:
        check_fields(self, k_T=NON_NEGATIVE, k_f=NON_NEGATIVE)


class VelocityFormationPolicy(SwarmPolicy):
    """A memoryless proportional law in the ``velocity`` action mode: the reference a learner in
    that mode has to beat, on the same observation and actions.

    Per vehicle ``i``, from its own observation row only (world frame, m/s): the leader commands
    ``k_T (p_T - p_i)``; a follower the mean over its neighbours ``j`` of
    ``v_j + k_f (|p_j - p_i| - d_ij) u_ij`` (``u_ij`` the unit vector to ``j``, ``v_j`` its
    velocity from the slot's relative velocity). The command is divided by the mode's gain
    (``residual_scale``, 3 m/s by default) and clipped to the action box; the hosted expert's
    thrust, attitude and tilt-barrier loops track it. No target-velocity estimate: the leader
    trails a target moving at ``v_T`` by about ``v_T / k_T``.

    Args:
        env: A ``parallel_env()`` or ``vector_env()`` in ``velocity`` mode.
        gains: :class:`VelocityLawGains`.
    """

    def __init__(self, env, gains: VelocityLawGains | None = None) -> None:
        core = core_of(env)
        if core.action_mode != "velocity":
            raise ValueError("VelocityFormationPolicy acts in action_mode='velocity' only")
        self.core = core
        self.gains = VelocityLawGains() if gains is None else gains
        self.agents = [f"quad_{i}" for i in range(core.n)]

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        """``(B, N, D)`` observations -> ``(B, N, 3)`` float32 actions."""
        o = checked_observations(obs, self.core).astype(np.float64)
        g = self.gains
        v = o[..., ol.VEL]
        follow = np.zeros_like(v)
        count = np.zeros(v.shape[:-1] + (1,))
        for mask, d, rel, rel_v in neighbour_slots(o, self.core.max_degree):
            dist = np.linalg.norm(rel, axis=-1, keepdims=True)
            u = rel / np.maximum(dist, 1e-9)
            follow += mask * (v + rel_v + g.k_f * (dist - d) * u)
            count += mask
        follow /= np.maximum(count, 1.0)
        lead = o[..., ol.LEADER][..., None]
        cmd = lead * g.k_T * o[..., ol.TARGET] + (1.0 - lead) * follow
        return np.clip(cmd / self.core.residual_scale, -1.0, 1.0).astype(np.float32)
