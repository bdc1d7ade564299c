"""The rollout recorder: one policy spec flown over a batch of seeds, recorded on one time grid.

:func:`record` builds one batched :class:`~quadformation_env.envs.core.FormationSim` of
``S = len(seeds)`` swarms in the spec's action mode (swarm ``b`` reset from
``gymnasium.utils.seeding.np_random(seeds[b])``, as ``parallel_env().reset(seed=s)``), flies
the spec's actor and returns a :class:`Recording`: the grid series ``t_k = k * metric_dt``
(edge RMS and max of ``e_ij``, interception error, the target-velocity estimator's error where
the actor has one), the per-step reductions of the env's constraint signals (minimum distance
and ``b3_z`` over every physics step, violations and the agent steps flagged), returns, control
effort and torque peaks over every control sample, safety-layer counts, the initial and final
formation, and how each episode ended. It is the one rollout loop of the harness:
:mod:`quadformation_env.harness.rl_eval` (policy comparison),
:func:`quadformation_env.harness.evaluation.monte_carlo` (the expert's Monte Carlo, with
``metric_dt`` the agent step and rejection of infeasible starts through ``prepare``) and
:mod:`quadformation_env.harness.scenario_report` (the scenario table) turn recordings into their
metrics.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..dynamics.actuators import MODE_WRENCH
from ..envs.core import FormationSim
from ..scenarios import CONSTRAINT_NAMES, Scenario
from .metrics import EPS_T
from .policies import PolicySpec, build_actor, seeded_generators

__all__ = ["METRIC_DT", "Recording", "record"]

METRIC_DT = 0.02
"""Default sampling period (s) of the grid series: the residual modes' agent step."""


@dataclass
class Recording:
    """What :func:`record` returns. ``T`` grid samples, ``S`` swarms (seed order), ``N`` vehicles.

    Grid series are NaN after an episode ended. Units SI.
    """

    spec: PolicySpec
    seeds: tuple[int, ...]
    t: np.ndarray  # (T,) s, the grid t_k = k * metric_dt
    t_end: float  # s, the time limit
    leader: int
    scenario: Scenario  # as flown (overrides applied)
    edges: np.ndarray  # (E, 2) the formation's edges (i, j)
    formation_rms: np.ndarray  # (T, S) m, RMS of e_ij over the edges
    edge_max: np.ndarray  # (T, S) m, max |e_ij|
    interception: np.ndarray  # (T, S) m, |p_leader - p_T|
    min_distance: np.ndarray  # (S,) m, all pairs, every physics step and the initial state
    min_b3z: np.ndarray  # (S,) cos(phi) cos(theta), every physics step and the initial state
    min_b3z_initial: np.ndarray  # (S,) the same at t = 0
    violation_steps: dict[str, np.ndarray]  # kind -> (S,) int, agent steps with that kind flagged
    episode_return: np.ndarray  # (S,) sum over agent steps of the swarm-mean reward
    termination: np.ndarray  # (S,) object: the termination reason, "truncated" at the time limit
    end_time: np.ndarray  # (S,) s
    effort_sq: np.ndarray  # (S,) sum over control samples of the agent-mean |a|^2 (applied action)
    effort_count: np.ndarray  # (S,) control samples in effort_sq
    torque_peak: np.ndarray  # (S,) N m, largest commanded |tau| (NaN in modes without a wrench)
    torque_peak_after_1s: np.ndarray  # (S,) N m, the same over t > 1 s
    torque_count_after_1s: np.ndarray  # (S,) control samples after 1 s
    initial_positions: np.ndarray  # (S, N, 3) m, at t = 0 (after ``prepare``)
    final_edge_error: np.ndarray  # (S, E) m, e_ij at the terminal state
    target_velocity_error: np.ndarray  # (T, S) m/s, |v_T hat - v_T| of the leader at t_k (NaN: no estimator)
    safety: dict[str, list[np.ndarray]] = field(default_factory=dict)  # key -> [(S,) non-zero, sum, count]
    example: dict[str, np.ndarray] | None = None  # first seed: t (T,), positions (T, N, 3), target (T, 3)
    wall_time: float = 0.0  # s

    @property
    def violated(self) -> dict[str, np.ndarray]:
        """kind -> ``(S,)`` bool, flagged at least once."""
        return {k: v > 0 for k, v in self.violation_steps.items()}


def build_core(spec: PolicySpec, scenario, num: int, duration: float | None, overrides: Mapping) -> FormationSim:
    """``FormationSim`` for ``spec``: core keywords to the core, the rest to ``make_scenario``."""
    kw = {**overrides, **spec.core_kwargs()}
    if duration is not None:
        kw["duration"] = float(duration)
    return FormationSim.build(scenario, num, **kw)


class SampleRecorder:
    """Accumulates effort and torque peaks over every control sample from the core's
    per-sample records (``FormationSim.sample_effort``, ``sample_torque_peak``, ``sample_times``)."""

    def __init__(self, core: FormationSim) -> None:
        self.core = core
        b = core.num_swarms
        self.sq, self.count = np.zeros(b), np.zeros(b)
        self.tau_peak, self.tau_peak1 = np.zeros(b), np.zeros(b)
        self.count1 = np.zeros(b)
        self.wrench = core.mode.actuator == MODE_WRENCH  # the setpoint is a wrench: its torques are peaks
        if not self.wrench:
            self.tau_peak[:] = self.tau_peak1[:] = np.nan

    def update(self, live: np.ndarray) -> None:
        """Add the control samples of the last agent step of the swarms in ``live``."""
        core = self.core
        for k in range(core.samples_per_step):  # sample by sample: the sums do not depend on the agent step
            self.sq += np.where(live, core.sample_effort[:, k], 0.0)
            self.count += live
            if self.wrench:
                tau = core.sample_torque_peak[:, k]
                self.tau_peak = np.where(live, np.maximum(self.tau_peak, tau), self.tau_peak)
                late = live & (core.sample_times[:, k] > 1.0 + EPS_T)
                self.count1 += late
                self.tau_peak1 = np.where(late, np.maximum(self.tau_peak1, tau), self.tau_peak1)


def _edge_errors(core: FormationSim) -> np.ndarray:
    """``(B, E)`` m, ``e_ij = |p_i - p_j| - d_ij`` of the true state."""
    pos = core.x[..., 0:3]
    return np.linalg.norm(pos[:, core.edges[:, 0]] - pos[:, core.edges[:, 1]], axis=-1) - core.edge_d


def record(spec: PolicySpec, scenario="paper", seeds: Sequence[int] = (0,), duration: float | None = None, *,
           metric_dt: float | None = METRIC_DT, keep_example: bool = False,
           prepare: Callable[[FormationSim, list, np.ndarray], np.ndarray] | None = None,
           on_step: Callable[[float, float], None] | None = None, **scenario_overrides) -> Recording:
    """Fly ``spec`` on ``seeds`` (one batched core, swarm ``b`` seeded with ``seeds[b]``) and record it.

    Every swarm runs until its first termination or the time limit; a swarm that has ended is
    held at zero action and no longer recorded. The grid series are sampled every
    ``metric_dt`` (a whole multiple of the spec's agent step; ``None``: every agent step) from the true state; the
    constraint signals are the env's, worst over every physics step. ``prepare(core, generators,
    obs) -> obs`` runs after the reset, before anything is recorded (e.g. to redraw initial states
    through ``core.reset(generators, mask)``); ``on_step(t, t_end)`` is called after every agent
    step (simulated time reached, episode length, s). An actor with a
    ``target_velocity_estimate()`` method (the expert's: ``(B, N, 3)`` m/s) has its leader's
    estimate scored at every grid sample, at the call on the observation of ``t_k``.

    Raises:
        ValueError: repeated seeds; ``metric_dt`` not a whole multiple of the agent step, or an
            episode that is not a whole number of grid samples.
    """
    seeds = tuple(int(s) for s in seeds)
    if len(set(seeds)) != len(seeds):
        raise ValueError("seeds must be distinct")
    t_wall = time.perf_counter()
    core = build_core(spec, scenario, len(seeds), duration, scenario_overrides)
    b, n = core.num_swarms, core.n
    if metric_dt is None:
        metric_dt = core.agent_dt
    ratio = metric_dt / core.agent_dt
    stride = round(ratio)
    if stride < 1 or abs(ratio - stride) > 1e-9 * ratio:
        raise ValueError(f"metric_dt = {metric_dt} s must be a whole multiple of {spec.label}'s agent step "
                         f"{core.agent_dt} s; pass evaluate(..., metric_dt=) a common multiple")
    if core.max_steps % stride:
        raise ValueError(f"the episode ({core.max_steps} agent steps of {core.agent_dt} s) is not a whole number of "
                         f"metric samples of {metric_dt} s; choose a duration that is a multiple of metric_dt")
    n_samples = core.max_steps // stride + 1
    t_end = core.max_steps * core.agent_dt
    sc = core.scenario
    d_c, cos_lim = sc.constraints.collision_distance, core.cos_tilt_limit
    leader = sc.leader

    gens = seeded_generators(seeds)
    obs = core.reset(gens)
    if prepare is not None:
        obs = prepare(core, gens, obs)
    actor = build_actor(spec, core, seeds)
    estimate = getattr(actor, "target_velocity_estimate", None)
    actor.reset()
    alive = np.ones(b, dtype=bool)
    rec = SampleRecorder(core)

    t_grid = np.arange(n_samples) * (stride * core.agent_dt)
    f_rms = np.full((n_samples, b), np.nan)
    e_max = np.full((n_samples, b), np.nan)
    icpt = np.full((n_samples, b), np.nan)
    vt_err = np.full((n_samples, b), np.nan)
    ex_pos = np.full((n_samples, n, 3), np.nan) if keep_example else None
    ex_tgt = np.full((n_samples, 3), np.nan) if keep_example else None

    def sample(k: int, rows: np.ndarray) -> None:
        e = _edge_errors(core)
        rms, emax = np.sqrt((e * e).mean(-1)), np.abs(e).max(-1)
        tp = sc.target.position(core.t)
        ic = np.linalg.norm(core.x[:, leader, 0:3] - tp, axis=-1)
        f_rms[k, rows], e_max[k, rows], icpt[k, rows] = rms[rows], emax[rows], ic[rows]
        if keep_example and rows[0]:
            ex_pos[k], ex_tgt[k] = core.x[0, :, 0:3], tp[0]

    sample(0, alive)
    pos0 = core.x[..., 0:3]
    iu, ju = np.triu_indices(n, 1)
    min_dist = np.linalg.norm(pos0[:, iu] - pos0[:, ju], axis=-1).min(-1) if n > 1 else np.full(b, np.inf)
    min_b3z = (1.0 - 2.0 * (core.x[..., 7] ** 2 + core.x[..., 8] ** 2)).min(-1)
    min_b3z0, pos0 = min_b3z.copy(), pos0.copy()
    final_e = np.full((b, len(core.edges)), np.nan)
    vsteps = {k: np.zeros(b, dtype=np.int64) for k in CONSTRAINT_NAMES}
    ret, live_steps = np.zeros(b), np.zeros(b)
    safety: dict[str, list[np.ndarray]] = {}
    reason = np.full(b, "", dtype=object)
    end_time = np.full(b, np.nan)
    for step in range(core.max_steps):
        with np.errstate(all="ignore"):
            act = np.asarray(actor.act(obs), dtype=np.float32)
        if estimate is not None and step % stride == 0:
            vt = estimate()
            if vt is not None:
                err = np.linalg.norm(vt[:, leader] - sc.target.velocity(core.t), axis=-1)
                vt_err[step // stride, alive] = err[alive]
        if not alive.all():
            act = np.where(alive[:, None, None], act, np.float32(0.0))
        live = alive.copy()
        res = core.step(act)
        if on_step is not None:
            on_step((step + 1) * core.agent_dt, t_end)
        rec.update(live)
        info = res.info
        min_dist = np.where(live, np.minimum(min_dist, info["margin_collision"].min(-1) + d_c), min_dist)
        min_b3z = np.where(live, np.minimum(min_b3z, info["margin_overturn"].min(-1) + cos_lim), min_b3z)
        for k in CONSTRAINT_NAMES:
            vsteps[k] += live & (info[f"cost_{k}"] > 0).any(-1)
        ret += np.where(live, res.reward.mean(-1), 0.0)
        live_steps += live
        for key, val in info.items():
            if key.startswith("safety") and np.asarray(val).dtype.kind in "biuf":
                v = np.asarray(val, dtype=np.float64).reshape(b, -1)
                acc = safety.setdefault(key, [np.zeros(b), np.zeros(b), np.zeros(b)])
                acc[0] += np.where(live, (v != 0).sum(-1), 0.0)
                acc[1] += np.where(live, v.sum(-1), 0.0)
                acc[2] += np.where(live, v.shape[1], 0)
        if (step + 1) % stride == 0:
            sample((step + 1) // stride, live)
        done = live & (res.terminated | res.truncated)
        if done.any():
            idx = np.flatnonzero(done)
            reason[idx] = [r if r else "truncated" for r in info["termination_reason"][idx]]
            end_time[idx] = info["time"][idx]
            final_e[idx] = _edge_errors(core)[idx]
            alive &= ~done
        if not alive.any():
            break
        obs = res.obs
    if alive.any():  # cannot happen with max_steps steps; guards against a core that never truncates
        reason[alive] = "truncated"
        end_time[alive] = core.t[alive]
        final_e[alive] = _edge_errors(core)[alive]

    return Recording(
        spec=spec, seeds=seeds, t=t_grid, t_end=t_end, leader=leader, scenario=sc, edges=core.edges.copy(),
        formation_rms=f_rms, edge_max=e_max,
        interception=icpt, min_distance=min_dist, min_b3z=min_b3z, min_b3z_initial=min_b3z0,
        violation_steps=vsteps, episode_return=ret,
        termination=reason, end_time=end_time, effort_sq=rec.sq, effort_count=rec.count, torque_peak=rec.tau_peak,
        torque_peak_after_1s=rec.tau_peak1, torque_count_after_1s=rec.count1, initial_positions=pos0,
        final_edge_error=final_e, target_velocity_error=vt_err, safety=safety,
        example=({"t": t_grid, "positions": ex_pos, "target": ex_tgt, "leader": np.array(leader)}
                 if keep_example else None),
        wall_time=time.perf_counter() - t_wall,
    )
