"""One agent step of every swarm in one compiled call: the core's hot path.

:func:`advance` runs the ``M`` control samples of an agent step. Per sample, for the whole
batch: the action map (with the hosted expert and the safety layer in the modes that host it),
the RK4 physics steps with the constraint checks (:func:`dynamics.integrate` or
:func:`dynamics.integrate_actuated`), the gust update, the clock, the noisy observation
(:func:`envs.sensors.observe`), sensing delay and dropout (:func:`envs.sensors.degrade`) and
the expert's next command (:func:`control.hosted.expert_sample`). Each of these is the one
implementation of its part; this function only sequences them, so a fused step gives the
same numbers, bit for bit, as calling the parts one by one from Python
(``tests/test_performance.py`` checks it against a recorded fixture of the parts so called).

The kernel also evaluates the disturbance and the target at every sample when they are of a
compiled kind (sinusoids: ``Disturbance.sinusoids``; a ``scenarios.Target``). What stays in
Python, once per agent step whatever ``M``, ``B`` or ``N``: checking the actions' shape and
dtype (their clipping and finiteness check open the compiled call), tabulating a disturbance
or target of any other kind (a user-replaceable numpy function of time) for all ``M``
samples in one vectorised call, and assembling the outputs.

The persistent arguments travel in one :class:`StepArgs` structure, which :func:`advance`
takes and unpacks by name: a call from Python unboxes about ten objects instead of about a
hundred.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.experimental import structref

from .._borrow import borrow
from .._structs import FieldStructRef, read_only_view
from ..control.hosted import expert_sample
from ..control.safety import limit_velocity_residual, scale_wrench_residual
from ..dynamics.disturbances import sinusoids_into
from ..dynamics.rigid_body import integrate, integrate_actuated
from ..dynamics.wind import advance_gusts
from ..scenarios.targets import target_into
from .modes import KIND_CTBR, KIND_RESIDUAL, KIND_RESIDUAL_VELOCITY, KIND_ROTOR, KIND_VELOCITY
from .sensors import degrade, observe
from .signals import SIG_COST, SIG_COSTS, SIG_MARGINS, SIG_SAFETY, SIG_TERMS, step_signals


@nb.njit(cache=True, error_model="numpy")
def setpoint(kind, applied, f_nom, tau_nom, max_rate, c_hi, out):
    """The action map: clipped actions ``applied`` (B, N, 4) -> setpoint ``out`` (B, N, 4).

    ``f = (a_0 + 1) / 2 f_max`` (N) and ``tau_k = a_k tau_max_k`` (N m) with the nominal
    limits, the rates ``a_k max_rate_k`` (rad/s) instead of torques for ``KIND_CTBR``, and
    ``(a_k + 1) / 2 c_hi_k`` (squared rotor speeds) for ``KIND_ROTOR``.
    """
    for b in range(out.shape[0]):
        for i in range(out.shape[1]):
            if kind == KIND_ROTOR:
                for c in range(4):
                    out[b, i, c] = 0.5 * (applied[b, i, c] + 1.0) * c_hi[b, i, c]
                continue
            out[b, i, 0] = 0.5 * (applied[b, i, 0] + 1.0) * f_nom[b, i]
            for c in range(3):
                if kind == KIND_CTBR:
                    out[b, i, 1 + c] = applied[b, i, 1 + c] * max_rate[c]
                else:
                    out[b, i, 1 + c] = applied[b, i, 1 + c] * tau_nom[b, i, c]


@nb.njit(cache=True, error_model="numpy")
def advance(s, actions, tk, sig, reward, icpt, reason, effort, terminated, truncated):
    """Advance every swarm by one agent step of ``samples`` control samples, in place.

    ``actions`` ``(B, N, A)`` float64 are clipped by :func:`clip_actions` into ``s.clipped``
    first; a non-finite entry returns its agent's flat index ``b * N + i`` and changes
    nothing. Otherwise returns -1. ``tk`` and ``sig ... truncated`` are this step's outputs;
    every other argument is a field of ``s`` (:class:`StepArgs`, :data:`STEP_FIELDS`), unpacked
    by name below.

    Fields and outputs (shapes with leading ``(B, N)`` unless stated):
        a (``clipped``): ``(B, N, A)`` clipped actions. kind: ``KIND_*`` of the action mode
            (``envs.modes``). samples: ``M``. control_dt: s. residual_scale: the action's gain
            (``ActionMode.scale``: the residual and velocity kinds).
        safety_on, safety_param: the safety layer and its ``h_ref`` (``residual``) or ``tau``
            (``residual_velocity``). d_c, r_c: collision distance and sensing range, m.
        safety_it, safety_am: ``(B, N)`` the layer's intervention flag and amount, each
            sample's added divided by ``M`` (zeroed first). sf_it, sf_am: scratch.
        f_nom, tau_nom: nominal action-map limits. max_rate: ``(3,)`` (``ctbr``).
        c_hi_cmd: ``(B, N, 4)`` rotor-channel maxima (``rotor``).
        res, applied, cmd: ``(B, N, 4)`` scratch: residual, applied action, setpoint.
        x, t: the batch state ``(B, N, 13)`` and clocks ``(B,)``.
        dist: ``(B, M, 2 n_sub + 1, N, 6)`` disturbance at the RK4 stage times of every sample
            (``(B, 0, ...)`` and unused when ``dist_compiled``).
        tpos: ``(B, M, 3)`` target position at the end of every sample, m.
        tk: ``(B, M + 1)`` out: the sample boundary times; times: ``(B, M, 2 n_sub + 1)``
            scratch: the disturbance clock (both by :func:`clock_table` of ``t``, ``phase``,
            ``tstage``).
        dist_compiled, dist_bias ... dist_sin: when set, the disturbance is evaluated here by
            :func:`dynamics.disturbances.sinusoids_into` of these arrays, sample by sample;
            otherwise ``dist`` holds the table the caller evaluated. target_compiled,
            target_code, target_prm: for ``tpos`` and :func:`scenarios.targets.target_into`, all
            samples at once.
        mass ... status: the plant and the constraint outputs of :func:`dynamics.integrate`.
        actuated ... produced: :func:`dynamics.integrate_actuated`'s extra arguments, used
            when ``actuated``.
        gusts ... gust_shared: :func:`dynamics.wind.advance_gusts`, used when ``gusts``.
        keys ... obs: :func:`envs.sensors.observe`.
        sensing ... rows_none: :func:`envs.sensors.degrade`, used when ``sensing``
            (``rows_all`` all True, ``rows_none`` all False, ``(B,)``).
        expert, ex_*: the hosted expert (:func:`control.hosted.expert_sample`'s arguments,
            ``ex_offset`` the velocity input of ``residual_velocity`` and ``velocity``), used when
            ``expert``.
        thresholds ... reason: :func:`envs.signals.step_signals` after the last sample, with
            ``sig`` ``(B, N, S)`` out: total cost, the 4 costs, the 4 margins, the 5 reward
            terms (``FormationSim.signal_keys``) and, with the expert, the safety layer's two
            numbers.
        effort: ``(B, M, 2)`` out, per sample: the mean over agents of ``|applied|^2`` (action
            units) and the largest ``|setpoint_k|``, k = 1..3 (the torques, N m, in the wrench
            and residual modes).
        steps: ``(B,)`` int64 agent-step counters, incremented. max_steps: truncation length.
        terminated, truncated, done: ``(B,)`` bool out: ``reason != 0``; ``steps >= max_steps``
            and not terminated; either.
    """
    # every field borrowed (quadformation_env._borrow; s holds them for the whole call): the calls
    # below then pass the arrays without atomic reference counting, which cost a fixed time per
    # call (about 15 % of a one-swarm step) and, with threads, contention on the counts of the
    # parameters that the chunks share
    a = borrow(s.clipped)
    bad = clip_actions(actions, a)
    if bad >= 0:
        return bad
    kind, samples, control_dt, residual_scale = s.kind, s.samples, s.control_dt, s.residual_scale
    safety_on, safety_param, d_c, r_c, dist_compiled = s.safety_on, s.safety_param, s.d_c, s.r_c, s.dist_compiled
    target_compiled, target_code, sim_dt, n_sub = s.target_compiled, s.target_code, s.sim_dt, s.n_sub
    actuated, act_mode, motors, gusts, gust_a = s.actuated, s.act_mode, s.motors, s.gusts, s.gust_a
    gust_shared, leader, sensing, dropout, n_slots = s.gust_shared, s.leader, s.sensing, s.dropout, s.n_slots
    expert, ex_dt, max_steps = s.expert, s.ex_dt, s.max_steps
    safety_it, safety_am, sf_it, sf_am = borrow(s.safety_it), borrow(s.safety_am), borrow(s.sf_it), borrow(s.sf_am)
    f_nom, tau_nom, max_rate, c_hi_cmd = borrow(s.f_nom), borrow(s.tau_nom), borrow(s.max_rate), borrow(s.c_hi_cmd)
    res, applied, cmd, x, t = borrow(s.res), borrow(s.applied), borrow(s.cmd), borrow(s.x), borrow(s.t)
    dist, tpos, phase, tstage = borrow(s.dist), borrow(s.tpos), borrow(s.phase), borrow(s.tstage)
    times, dist_bias, dist_freqs = borrow(s.times), borrow(s.dist_bias), borrow(s.dist_freqs)
    dist_cos, dist_sin, target_prm, mass = borrow(s.dist_cos), borrow(s.dist_sin), borrow(s.target_prm), borrow(s.mass)
    inertia, inertia_inv, edges, edge_d = borrow(s.inertia), borrow(s.inertia_inv), borrow(s.edges), borrow(s.edge_d)
    funnel, limits, min_pair, max_edge = borrow(s.funnel), borrow(s.limits), borrow(s.min_pair), borrow(s.max_edge)
    funnel_m, min_b3z, status, alloc = borrow(s.funnel_m), borrow(s.min_b3z), borrow(s.status), borrow(s.alloc)
    mix, c_lo, c_hi, lag_half = borrow(s.mix), borrow(s.c_lo), borrow(s.c_hi), borrow(s.lag_half)
    c_state, ring, ring_pos, rate_kp = borrow(s.c_state), borrow(s.ring), borrow(s.ring_pos), borrow(s.rate_kp)
    j_nom, drag_k, air, ext_force = borrow(s.j_nom), borrow(s.drag_k), borrow(s.air), borrow(s.ext_force)
    produced, gust, wind_mean = borrow(s.produced), borrow(s.gust), borrow(s.wind_mean)
    wind_counters, gust_s, keys = borrow(s.wind_counters), borrow(s.gust_s), borrow(s.keys)
    counters, noise, slot_nbr, slot_d = borrow(s.counters), borrow(s.noise), borrow(s.slot_nbr), borrow(s.slot_d)
    obs, sense_ring, sense_pos, rows_all = borrow(s.obs), borrow(s.sense_ring), borrow(s.sense_pos), borrow(s.rows_all)
    rows_none, ex_applied, ex_mu = borrow(s.rows_none), borrow(s.ex_applied), borrow(s.ex_mu)
    ex_offset, ex_state, ex_init = borrow(s.ex_offset), borrow(s.ex_state), borrow(s.ex_init)
    ex_mass, ex_inertia, ex_fmax = borrow(s.ex_mass), borrow(s.ex_inertia), borrow(s.ex_fmax)
    ex_taumax, ex_gains, ex_obs64 = borrow(s.ex_taumax), borrow(s.ex_gains), borrow(s.ex_obs64)
    ex_scaled, ex_wrench, ex_flags = borrow(s.ex_scaled), borrow(s.ex_wrench), borrow(s.ex_flags)
    ex_diag, ex_action, thresholds = borrow(s.ex_diag), borrow(s.ex_action), borrow(s.thresholds)
    weights, term_cols, steps, done = borrow(s.weights), borrow(s.term_cols), borrow(s.steps), borrow(s.done)
    nb_, n, na = a.shape
    clock_table(t, phase, control_dt, tstage, tk, times)
    # a sinusoidal disturbance is evaluated for one sample at a time, just before its physics,
    # into a scratch that stays in cache (a table of all M samples, 2 400 bytes a vehicle in
    # residual mode, was written and read back from beyond the cache at large B)
    ts = times.shape[2]
    d_times = np.empty(nb_ * ts if dist_compiled else 0)
    d_scratch = np.empty((nb_ if dist_compiled else 0, 1, ts, n, 6))
    if target_compiled:
        for b in range(nb_):
            target_into(target_code, 0, target_prm, tk[b, 1:], tpos[b])
    safety_it[:] = 0.0
    safety_am[:] = 0.0
    for k in range(samples):
        # action map: the setpoint of this sample
        if kind == KIND_RESIDUAL or kind == KIND_RESIDUAL_VELOCITY or kind == KIND_VELOCITY:
            nr = 4 if kind == KIND_RESIDUAL else 3
            r = res[:, :, :nr]
            for b in range(nb_):
                for i in range(n):
                    for c in range(nr):
                        r[b, i, c] = residual_scale * a[b, i, c]
            if safety_on:
                if kind == KIND_RESIDUAL:
                    scale_wrench_residual(obs, r, n_slots, safety_param, d_c, r_c, sf_it, sf_am)
                else:
                    limit_velocity_residual(obs, r, n_slots, safety_param, d_c, r_c, sf_it, sf_am)
                for b in range(nb_):
                    for i in range(n):
                        safety_it[b, i] += sf_it[b, i] / samples
                        safety_am[b, i] += sf_am[b, i] / samples
            for b in range(nb_):
                for i in range(n):
                    for c in range(4):
                        if kind == KIND_RESIDUAL:
                            applied[b, i, c] = min(max(ex_action[b, i, c] + r[b, i, c], -1.0), 1.0)
                        else:
                            applied[b, i, c] = ex_action[b, i, c]
                    if kind != KIND_RESIDUAL:  # the velocity input of the hosted expert
                        for c in range(3):
                            ex_offset[b, i, c] = r[b, i, c]
        else:
            for b in range(nb_):
                for i in range(n):
                    for c in range(na):
                        applied[b, i, c] = a[b, i, c]
        setpoint(kind, applied, f_nom, tau_nom, max_rate, c_hi_cmd, cmd)
        for b in range(nb_):
            sq = 0.0
            peak = 0.0
            for i in range(n):
                q = 0.0
                for c in range(4):
                    q += applied[b, i, c] * applied[b, i, c]
                sq += q
                for c in range(1, 4):
                    peak = max(peak, abs(cmd[b, i, c]))
            effort[b, k, 0] = sq / n
            effort[b, k, 1] = peak
        if expert:
            ex_applied[:] = cmd
        # physics: n_sub RK4 steps with the constraint checks
        if dist_compiled:
            for b in range(nb_):
                for st in range(ts):
                    d_times[b * ts + st] = times[b, k, st]
            sinusoids_into(d_times, dist_bias, dist_freqs, dist_cos, dist_sin, d_scratch.reshape((-1, n, 6)))
            dk = d_scratch[:, 0]
        else:
            dk = dist[:, k]
        if actuated:
            integrate_actuated(x, cmd, act_mode, mass, inertia, inertia_inv, dk, t, sim_dt, n_sub, edges, edge_d,
                               funnel, limits, min_pair, max_edge, funnel_m, min_b3z, status, k > 0, motors, alloc,
                               mix, c_lo, c_hi, lag_half, c_state, ring, ring_pos, rate_kp, j_nom, tau_nom, drag_k,
                               air, ext_force, produced)
        else:
            integrate(x, cmd, mass, inertia, inertia_inv, dk, t, sim_dt, n_sub, edges, edge_d, funnel, limits,
                      min_pair, max_edge, funnel_m, min_b3z, status, k > 0)
        if gusts:
            advance_gusts(gust, wind_mean, air, keys, wind_counters, gust_a, gust_s, gust_shared)
        for b in range(nb_):
            t[b] += control_dt
        # measurement and the expert's next command
        observe(x, tpos[:, k], t, keys, counters, noise, slot_nbr, slot_d, leader, funnel, obs)
        if sensing:
            degrade(obs, rows_all, rows_none, sense_ring, sense_pos, keys, counters, dropout, n_slots)
        if expert:
            expert_sample(obs, ex_applied, ex_mu, ex_offset, ex_state, ex_init, ex_mass, ex_inertia, ex_fmax,
                          ex_taumax, funnel, ex_gains, ex_dt, f_nom, tau_nom, ex_obs64, ex_scaled, ex_wrench,
                          ex_flags, ex_diag, ex_action, k == samples - 1)
            d = obs.shape[2]
            for b in range(nb_):
                for i in range(n):
                    for c in range(4):
                        obs[b, i, d - 4 + c] = ex_action[b, i, c]
    # constraint signals, rewards and termination of the agent step
    step_signals(x, min_pair, max_edge, funnel_m, min_b3z, status, edges, edge_d, thresholds, leader,
                 tpos[:, samples - 1], a, weights, sig[:, :, SIG_COSTS:SIG_MARGINS], sig[:, :, SIG_MARGINS:SIG_TERMS],
                 sig[:, :, SIG_TERMS:SIG_SAFETY], reward, icpt, sig[:, :, SIG_COST], term_cols, reason)
    for b in range(nb_):
        if sig.shape[2] > SIG_SAFETY:  # the safety layer's two columns (modes with a safety layer)
            for i in range(n):
                sig[b, i, SIG_SAFETY] = safety_it[b, i]
                sig[b, i, SIG_SAFETY + 1] = safety_am[b, i]
        steps[b] += 1
        terminated[b] = reason[b] != 0
        truncated[b] = steps[b] >= max_steps and not terminated[b]
        done[b] = terminated[b] or truncated[b]
    return -1


@nb.njit(cache=True, error_model="numpy")
def clock_table(t, phase, control_dt, tstage, tk, times):
    """Sample clocks of one agent step: ``tk (B, M + 1)`` the times at the sample boundaries
    (``t``, then repeated additions of ``control_dt``, exactly as :func:`advance` advances
    ``t``) and ``times (B, M, T)`` the disturbance clock ``tk + phase + tstage`` at the RK4
    stages of every sample."""
    for b in range(t.shape[0]):
        tk[b, 0] = t[b]
        for k in range(1, tk.shape[1]):
            tk[b, k] = tk[b, k - 1] + control_dt
        for k in range(times.shape[1]):
            base = tk[b, k] + phase[b]
            for s in range(times.shape[2]):
                times[b, k, s] = base + tstage[s]


@nb.njit(cache=True, error_model="numpy")
def clip_actions(a, out):
    """``out = clip(a, -1, 1)`` for finite ``a`` (B, N, A); returns the flat index ``b * N + i``
    of the first agent with a non-finite entry, or -1 (then ``out`` is complete)."""
    for b in range(a.shape[0]):
        for i in range(a.shape[1]):
            for c in range(a.shape[2]):
                v = a[b, i, c]
                if not np.isfinite(v):
                    return b * a.shape[1] + i
                out[b, i, c] = min(max(v, -1.0), 1.0)
    return -1


@nb.njit(cache=True, parallel=True, error_model="numpy")
def advance_chunks(chunks, bounds, clipped, tk, sig, reward, icpt, reason, effort, terminated, truncated):
    """:func:`advance` of every chunk of swarms, the chunks shared out over numba's thread
    pool (``prange``; as many threads as ``numba.set_num_threads`` allows the caller).

    ``chunks`` is a typed list of :class:`StepArgs` of consecutive swarms ``bounds[c, 0] <=
    b < bounds[c, 1]`` (:func:`pack_chunks`); ``clipped`` ``(B, N, A)`` holds the actions
    already clipped and checked finite (:func:`clip_actions`; the chunks' ``clipped`` fields
    are its views), and ``tk ... truncated`` are :func:`advance`'s outputs for the whole
    batch. Swarms are independent and every chunk writes only its own rows, so the result is
    bitwise that of the chunks one after another, for any number of threads.
    """
    for c in nb.prange(bounds.shape[0]):
        b0, b1 = bounds[c, 0], bounds[c, 1]
        advance(chunks[np.int64(c)], clipped[b0:b1], tk[b0:b1], sig[b0:b1], reward[b0:b1], icpt[b0:b1], reason[b0:b1],
                effort[b0:b1], terminated[b0:b1], truncated[b0:b1])


# ---------------------------------------------------------------------------------------------
# The persistent arguments of advance, packed once
# ---------------------------------------------------------------------------------------------
STEP_FIELDS = (
    "clipped",
    "kind", "samples", "control_dt", "residual_scale", "safety_on", "safety_param", "d_c", "r_c", "safety_it",
    "safety_am", "sf_it", "sf_am", "f_nom", "tau_nom", "max_rate", "c_hi_cmd", "res", "applied", "cmd", "x", "t",
    "dist", "tpos", "phase", "tstage", "times", "dist_compiled", "dist_bias", "dist_freqs", "dist_cos", "dist_sin",
    "target_compiled", "target_code", "target_prm", "mass", "inertia", "inertia_inv", "sim_dt", "n_sub", "edges",
    "edge_d", "funnel", "limits", "min_pair", "max_edge", "funnel_m", "min_b3z", "status", "actuated", "act_mode",
    "motors", "alloc", "mix", "c_lo", "c_hi", "lag_half", "c_state", "ring", "ring_pos", "rate_kp", "j_nom", "drag_k",
    "air", "ext_force", "produced", "gusts", "gust", "wind_mean", "wind_counters", "gust_a", "gust_s", "gust_shared",
    "keys", "counters", "noise", "slot_nbr", "slot_d", "leader", "obs", "sensing", "sense_ring", "sense_pos",
    "dropout", "n_slots", "rows_all", "rows_none", "expert", "ex_applied", "ex_mu", "ex_offset", "ex_state",
    "ex_init", "ex_mass", "ex_inertia", "ex_fmax", "ex_taumax", "ex_gains", "ex_dt", "ex_obs64", "ex_scaled",
    "ex_wrench", "ex_flags", "ex_diag", "ex_action", "thresholds", "weights", "term_cols", "steps", "max_steps",
    "done",
)  # fmt: skip
"""The arguments of :func:`advance` that persist across agent steps, in order, and the
buffer ``clipped`` of the clipped actions ``a``: the fields of :class:`StepArgs`. The raw
actions and the per-step outputs are passed to :func:`advance` at every call."""

READ_ONLY_FIELDS = frozenset((
    "f_nom", "tau_nom", "max_rate", "c_hi_cmd", "mass", "inertia", "inertia_inv", "edges", "edge_d", "funnel",
    "limits", "tstage", "dist_bias", "dist_freqs", "dist_cos", "dist_sin", "target_prm", "alloc", "mix", "c_lo",
    "c_hi", "lag_half", "rate_kp", "j_nom", "drag_k", "gust_s", "noise", "slot_nbr", "slot_d", "rows_all",
    "rows_none", "ex_mu", "ex_mass", "ex_inertia", "ex_fmax", "ex_taumax", "ex_gains", "thresholds", "weights",
    "term_cols",
))  # fmt: skip
"""Parameters :func:`advance` only reads. They are packed as read-only views whatever the
source array's flag, so that a scenario with writable parameters and one with frozen ones
share one compiled signature."""


@structref.register
class StepArgsType(FieldStructRef):
    """Numba type of :class:`StepArgs`."""


class StepArgs(structref.StructRefProxy):
    """:data:`STEP_FIELDS` in one compiled object (build with :func:`pack_step_args`).

    It holds references to the core's arrays, which the kernel updates in place; passing it
    costs one unboxing instead of one per array (about 85 ns each, ~8 us per call for ~100).
    Scalars are copied in, so changing one (``residual_scale``, the safety layer) means
    packing again.
    """


structref.define_proxy(StepArgs, StepArgsType, list(STEP_FIELDS))


@nb.njit(cache=True)
def _pack(args):
    return StepArgs(*args)


PER_SWARM_FIELDS = frozenset((
    "clipped", "safety_it", "safety_am", "sf_it", "sf_am", "f_nom", "tau_nom", "c_hi_cmd", "res", "applied", "cmd", "x",
    "t", "dist", "tpos", "phase", "times", "mass", "inertia", "inertia_inv", "min_pair", "max_edge", "funnel_m",
    "min_b3z", "status", "alloc", "mix", "c_lo", "c_hi", "lag_half", "c_state", "ring", "ring_pos", "j_nom", "drag_k",
    "air", "ext_force", "produced", "gust", "wind_mean", "wind_counters", "keys", "counters", "obs", "sense_ring",
    "sense_pos", "rows_all", "rows_none", "ex_applied", "ex_mu", "ex_offset", "ex_state", "ex_init", "ex_mass",
    "ex_inertia", "ex_fmax", "ex_taumax", "ex_obs64", "ex_scaled", "ex_wrench", "ex_flags", "ex_diag", "ex_action",
    "steps", "done",
))  # fmt: skip
"""Fields of :class:`StepArgs` whose leading axis is the swarm (length B, or 0 for a part that
is off); every other field is shared by all swarms."""


def pack_chunks(values: dict, num_swarms: int, chunk: int) -> list[tuple[int, int, StepArgs]]:
    """``(b0, b1, StepArgs)`` for consecutive chunks of ``chunk`` swarms: the
    :data:`PER_SWARM_FIELDS` of ``values`` as views ``[b0:b1]`` (the kernel's updates land in the
    full arrays), the rest as they are. Swarms are independent, so :func:`advance` on the
    chunks one after another gives bitwise the result of one call on the batch, with a
    chunk's state kept in cache over its control samples."""
    for k in PER_SWARM_FIELDS:
        if values[k].shape[0] not in (0, num_swarms):
            raise ValueError(f"pack_chunks: {k} has leading length {values[k].shape[0]}, not B = {num_swarms} or 0")
    return [(b0, min(b0 + chunk, num_swarms),
             pack_step_args({k: v[b0:b0 + chunk] if k in PER_SWARM_FIELDS else v for k, v in values.items()}))
            for b0 in range(0, num_swarms, chunk)]  # fmt: skip


def pack_step_args(values: dict) -> StepArgs:
    """A :class:`StepArgs` of ``values`` (every name of :data:`STEP_FIELDS`; no other)."""
    if set(values) != set(STEP_FIELDS):
        raise ValueError(f"pack_step_args: missing {sorted(set(STEP_FIELDS) - set(values))}, "
                         f"unknown {sorted(set(values) - set(STEP_FIELDS))}")
    return _pack(tuple(read_only_view(values[k]) if k in READ_ONLY_FIELDS else values[k] for k in STEP_FIELDS))
