"""One agent step of every swarm in one compiled call: the core's hot path.

:func:`advance` runs the ``M`` control samples of an agent step. Per sample, for the whole
batch: the action map (with the hosted expert and the safety layer in the modes that host it),
the RK4 physics steps with the constraint checks (:func:`dynamics.integrate` or
:func:`dynamics.integrate_actuated`), the gust update, the clock, the noisy observation
(:func:`envs.sensors.observe`), sensing delay and dropout (:func:`envs.sensors.degrade`) and
the expert's next command (:func:`control.hosted.expert_sample`). Each of these is the one
implementation of its part; this function only sequences them, so a fused step gives the
same numbers, bit for bit, as calling the parts one by one from Python
(``tests/envs/test_fused.py`` checks it against a recorded fixture of the parts so called).

The kernel also evaluates the disturbance and the target at every sample when they are of a
compiled kind (sinusoids: ``Disturbance.sinusoids``; a ``scenarios.Target``). What stays in
Python, once per agent step whatever ``M``, ``B`` or ``N``: checking the actions' shape and
dtype (their clipping and finiteness check open the compiled call), tabulating a disturbance
or target of any other kind (a user-replaceable numpy function of time) for all ``M``
samples in one vectorised call, and assembling the outputs.

The persistent state travels in one :class:`StepState`: a few subsystem structures
(:data:`PARTS`: the action map and safety layer, the plant, the actuators, the wind and
disturbances, the sensing, the hosted expert, the task signals), each a compiled structure
with a shape per field and a ``create`` in the module beside the code that owns it
(``envs.action_state``, ``dynamics.plant_state``, ``dynamics.actuator_state``,
``dynamics.disturbance_state``, ``envs.sensing_state``, ``control.hosted``,
``envs.signal_state``). A part that is off is its empty structure (zero-length arrays), which
:func:`advance` recognises and skips. A call from Python unboxes about ten objects instead of
about a hundred.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.experimental import structref

from .._borrow import borrow
from .._structs import FieldStructRef
from ..control.hosted import EXPERT_LAYOUT, expert_sample, hosts_expert
from ..control.safety import limit_velocity_residual, scale_wrench_residual
from ..dynamics.actuator_state import LAYOUT as ACTUATOR_LAYOUT
from ..dynamics.actuator_state import is_on as actuators_on
from ..dynamics.disturbance_state import LAYOUT as DISTURBANCE_LAYOUT
from ..dynamics.disturbance_state import has_gusts, tabulated
from ..dynamics.disturbances import sinusoids_into
from ..dynamics.plant_state import LAYOUT as PLANT_LAYOUT
from ..dynamics.rigid_body import integrate, integrate_actuated
from ..dynamics.wind import advance_gusts
from ..scenarios.targets import target_into
from .action_state import LAYOUT as ACTION_LAYOUT
from .action_state import safety_on
from .modes import KIND_CTBR, KIND_RESIDUAL, KIND_RESIDUAL_VELOCITY, KIND_ROTOR, KIND_VELOCITY
from .sensing_state import LAYOUT as SENSING_LAYOUT
from .sensing_state import degrades
from .sensors import degrade, observe
from .signal_state import LAYOUT as SIGNAL_LAYOUT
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
    """Advance every swarm by one agent step of ``M`` control samples, in place.

    ``s`` is a :class:`StepState`: the subsystem structures ``action``
    (:class:`envs.action_state.ActionState`), ``plant`` (:class:`dynamics.plant_state.PlantState`),
    ``actuators`` (:class:`dynamics.actuator_state.ActuatorState`), ``disturbances``
    (:class:`dynamics.disturbance_state.DisturbanceState`), ``sensing``
    (:class:`envs.sensing_state.SensingState`), ``expert`` (:class:`control.hosted.ExpertArgs`)
    and ``signals`` (:class:`envs.signal_state.SignalState`), their fields documented there. A
    part that is off is an empty structure (zero-length arrays), which the step skips.

    ``actions`` ``(B, N, A)`` float64 are clipped by :func:`clip_actions` into
    ``s.action.clipped`` first; a non-finite entry returns its agent's flat index ``b * N + i``
    and changes nothing. Otherwise returns -1. The outputs (leading ``(B,)``):

        tk: ``(B, M + 1)`` the sample boundary times (:func:`clock_table`), s.
        sig: ``(B, N, S)`` total cost, the 4 costs, the 4 margins, the reward terms and the
            formation error (``FormationSim.signal_keys``) and, in the modes with a safety
            layer, its two numbers (:func:`envs.signals.step_signals` after the last sample).
        reward: ``(B, N)``. icpt: ``(B,)`` interception error, m. reason: ``(B,)`` int64
            termination code (``core.TERMINATION_REASONS``).
        effort: ``(B, M, 2)`` per sample: the mean over agents of ``|applied|^2`` (action
            units) and the largest ``|setpoint_k|``, k = 1..3 (the torques, N m, in the wrench
            and residual modes).
        terminated, truncated: ``(B,)`` bool: ``reason != 0``; ``steps >= max_steps`` and not
            terminated (``s.signals.done``: either).
    """
    # every array borrowed (quadformation_env._borrow; s holds them for the whole call): the calls
    # below then pass the arrays without atomic reference counting, which cost a fixed time per
    # call (about 15 % of a one-swarm step) and, with threads, contention on the counts of the
    # parameters that the chunks share
    act, pl, ac, di, se, ex, sg = s.action, s.plant, s.actuators, s.disturbances, s.sensing, s.expert, s.signals
    a = borrow(act.clipped)
    bad = clip_actions(actions, a)
    if bad >= 0:
        return bad
    # the action map and the safety layer
    kind, samples, control_dt, scale = act.kind, act.samples, act.control_dt, act.scale
    safety, safety_param = safety_on(act), act.safety_param
    collision_distance, sensing_range = act.collision_distance, act.sensing_range
    intervened, amount = borrow(act.intervened), borrow(act.amount)
    sample_intervened, sample_amount = borrow(act.sample_intervened), borrow(act.sample_amount)
    thrust_max, torque_max = borrow(act.thrust_max), borrow(act.torque_max)
    rate_max, channel_max = borrow(act.rate_max), borrow(act.channel_max)
    residual, applied, command = borrow(act.residual), borrow(act.applied), borrow(act.command)
    # the plant
    x, t, mass, inertia, inertia_inv = borrow(pl.x), borrow(pl.t), borrow(pl.mass), borrow(pl.inertia), borrow(
        pl.inertia_inv)
    sim_dt, substeps, edges, edge_lengths = pl.sim_dt, pl.substeps, borrow(pl.edges), borrow(pl.edge_lengths)
    funnel, limits, min_pair, max_edge = borrow(pl.funnel), borrow(pl.limits), borrow(pl.min_pair), borrow(pl.max_edge)
    funnel_margin, min_b3z, status = borrow(pl.funnel_margin), borrow(pl.min_b3z), borrow(pl.status)
    # the actuators
    actuated, act_mode, motors = actuators_on(ac), ac.mode, ac.motors
    allocation, mixer, channel_min = borrow(ac.allocation), borrow(ac.mixer), borrow(ac.channel_min)
    channel_max_act, lag_decay, channels = borrow(ac.channel_max), borrow(ac.lag_decay), borrow(ac.channels)
    latency_ring, latency_pos, rate_gains = borrow(ac.latency_ring), borrow(ac.latency_pos), borrow(ac.rate_gains)
    nominal_inertia, drag_coeff, air_velocity = borrow(ac.nominal_inertia), borrow(ac.drag_coeff), borrow(
        ac.air_velocity)
    external_force, produced = borrow(ac.external_force), borrow(ac.produced)
    # wind and disturbances
    dist_table_on, gusts = tabulated(di), has_gusts(di)
    phase, stage_offsets, stage_times = borrow(di.phase), borrow(di.stage_offsets), borrow(di.stage_times)
    dist_table, dist_bias, dist_freqs = borrow(di.table), borrow(di.bias), borrow(di.frequencies)
    dist_cos, dist_sin, gust, wind_mean = borrow(di.cos), borrow(di.sin), borrow(di.gust), borrow(di.wind_mean)
    gust_air, gust_counters, gust_spread = borrow(di.air_velocity), borrow(di.gust_counters), borrow(di.gust_spread)
    gust_decay, gust_shared = di.gust_decay, di.gust_shared
    # sensing
    keys, counters, noise = borrow(se.keys), borrow(se.counters), borrow(se.noise)
    slot_neighbour, slot_distance, leader, obs = borrow(se.slot_neighbour), borrow(se.slot_distance), se.leader, borrow(
        se.obs)
    degraded, sense_ring, sense_pos = degrades(se), borrow(se.ring), borrow(se.ring_pos)
    dropout, slots, rows_all, rows_none = se.dropout, se.slots, borrow(se.rows_all), borrow(se.rows_none)
    # the hosted expert
    expert = hosts_expert(ex)
    ex_applied, ex_mu, ex_offset, ex_state = borrow(ex.applied), borrow(ex.mu), borrow(ex.v_offset), borrow(ex.state)
    ex_init, ex_mass, ex_inertia = borrow(ex.needs_init), borrow(ex.mass), borrow(ex.inertia)
    ex_fmax, ex_taumax, ex_gains, ex_dt = borrow(ex.f_max), borrow(ex.tau_max), borrow(ex.gains), ex.dt
    ex_obs64, ex_scaled, ex_wrench = borrow(ex.obs64), borrow(ex.scaled), borrow(ex.wrench)
    ex_flags, ex_diag, ex_action = borrow(ex.flags), borrow(ex.diag), borrow(ex.action)
    # the task signals
    target_positions, target_kind, target_params = borrow(sg.target_positions), sg.target_kind, borrow(
        sg.target_params)
    thresholds, weights, terminating = borrow(sg.thresholds), borrow(sg.weights), borrow(sg.terminating)
    steps, max_steps, done = borrow(sg.steps), sg.max_steps, borrow(sg.done)

    nb_, n, na = a.shape
    clock_table(t, phase, control_dt, stage_offsets, tk, stage_times)
    # a sinusoidal disturbance is evaluated for one sample at a time, just before its physics,
    # into a scratch that stays in cache (a table of all M samples, 2 400 bytes a vehicle in
    # residual mode, was written and read back from beyond the cache at large B)
    ts = stage_times.shape[2]
    d_times = np.empty(0 if dist_table_on else nb_ * ts)
    d_scratch = np.empty((0 if dist_table_on else nb_, 1, ts, n, 6))
    if target_kind >= 0:
        for b in range(nb_):
            target_into(target_kind, 0, target_params, tk[b, 1:], target_positions[b])
    intervened[:] = 0.0
    amount[:] = 0.0
    for k in range(samples):
        # action map: the setpoint of this sample
        if kind == KIND_RESIDUAL or kind == KIND_RESIDUAL_VELOCITY or kind == KIND_VELOCITY:
            nr = 4 if kind == KIND_RESIDUAL else 3
            r = residual[:, :, :nr]
            for b in range(nb_):
                for i in range(n):
                    for c in range(nr):
                        r[b, i, c] = scale * a[b, i, c]
            if safety:
                if kind == KIND_RESIDUAL:
                    scale_wrench_residual(obs, r, slots, safety_param, collision_distance, sensing_range,
                                          sample_intervened, sample_amount)
                else:
                    limit_velocity_residual(obs, r, slots, safety_param, collision_distance, sensing_range,
                                            sample_intervened, sample_amount)
                for b in range(nb_):
                    for i in range(n):
                        intervened[b, i] += sample_intervened[b, i] / samples
                        amount[b, i] += sample_amount[b, i] / samples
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
        setpoint(kind, applied, thrust_max, torque_max, rate_max, channel_max, command)
        for b in range(nb_):
            sq = 0.0
            peak = 0.0
            for i in range(n):
                q = 0.0
                for c in range(4):
                    q += applied[b, i, c] * applied[b, i, c]
                sq += q
                for c in range(1, 4):
                    peak = max(peak, abs(command[b, i, c]))
            effort[b, k, 0] = sq / n
            effort[b, k, 1] = peak
        if expert:
            ex_applied[:] = command
        # physics: the RK4 steps of the sample with the constraint checks
        if dist_table_on:
            dk = dist_table[:, k]
        else:
            for b in range(nb_):
                for st in range(ts):
                    d_times[b * ts + st] = stage_times[b, k, st]
            sinusoids_into(d_times, dist_bias, dist_freqs, dist_cos, dist_sin, d_scratch.reshape((-1, n, 6)))
            dk = d_scratch[:, 0]
        if actuated:
            integrate_actuated(x, command, act_mode, mass, inertia, inertia_inv, dk, t, sim_dt, substeps, edges,
                               edge_lengths, funnel, limits, min_pair, max_edge, funnel_margin, min_b3z, status, k > 0,
                               motors, allocation, mixer, channel_min, channel_max_act, lag_decay, channels,
                               latency_ring, latency_pos, rate_gains, nominal_inertia, torque_max, drag_coeff,
                               air_velocity, external_force, produced)
        else:
            integrate(x, command, mass, inertia, inertia_inv, dk, t, sim_dt, substeps, edges, edge_lengths, funnel,
                      limits, min_pair, max_edge, funnel_margin, min_b3z, status, k > 0)
        if gusts:
            advance_gusts(gust, wind_mean, gust_air, keys, gust_counters, gust_decay, gust_spread, gust_shared)
        for b in range(nb_):
            t[b] += control_dt
        # measurement and the expert's next command
        observe(x, target_positions[:, k], t, keys, counters, noise, slot_neighbour, slot_distance, leader, funnel,
                obs)
        if degraded:
            degrade(obs, rows_all, rows_none, sense_ring, sense_pos, keys, counters, dropout, slots)
        if expert:
            expert_sample(obs, ex_applied, ex_mu, ex_offset, ex_state, ex_init, ex_mass, ex_inertia, ex_fmax,
                          ex_taumax, funnel, ex_gains, ex_dt, thrust_max, torque_max, ex_obs64, ex_scaled, ex_wrench,
                          ex_flags, ex_diag, ex_action, k == samples - 1)
            d = obs.shape[2]
            for b in range(nb_):
                for i in range(n):
                    for c in range(4):
                        obs[b, i, d - 4 + c] = ex_action[b, i, c]
    # constraint signals, rewards and termination of the agent step
    step_signals(x, min_pair, max_edge, funnel_margin, min_b3z, status, edges, edge_lengths, thresholds, leader,
                 target_positions[:, samples - 1], a, weights, sig[:, :, SIG_COSTS:SIG_MARGINS],
                 sig[:, :, SIG_MARGINS:SIG_TERMS], sig[:, :, SIG_TERMS:SIG_SAFETY], reward, icpt, sig[:, :, SIG_COST],
                 terminating, reason)
    for b in range(nb_):
        if sig.shape[2] > SIG_SAFETY:  # the safety layer's two columns (modes with a safety layer)
            for i in range(n):
                sig[b, i, SIG_SAFETY] = intervened[b, i]
                sig[b, i, SIG_SAFETY + 1] = amount[b, i]
        steps[b] += 1
        terminated[b] = reason[b] != 0
        truncated[b] = steps[b] >= max_steps and not terminated[b]
        done[b] = terminated[b] or truncated[b]
    return -1


@nb.njit(cache=True, error_model="numpy")
def clock_table(t, phase, control_dt, stage_offsets, tk, times):
    """Sample clocks of one agent step: ``tk (B, M + 1)`` the times at the sample boundaries
    (``t``, then repeated additions of ``control_dt``, exactly as :func:`advance` advances
    ``t``) and ``times (B, M, T)`` the disturbance clock ``tk + phase + stage_offsets`` at the
    RK4 stages of every sample (``stage_offsets`` ``(T,)``, s)."""
    for b in range(t.shape[0]):
        tk[b, 0] = t[b]
        for k in range(1, tk.shape[1]):
            tk[b, k] = tk[b, k - 1] + control_dt
        for k in range(times.shape[1]):
            base = tk[b, k] + phase[b]
            for s in range(times.shape[2]):
                times[b, k, s] = base + stage_offsets[s]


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

    ``chunks`` is a typed list of :class:`StepState` of consecutive swarms ``bounds[c, 0] <=
    b < bounds[c, 1]`` (:func:`pack_chunks`); ``clipped`` ``(B, N, A)`` holds the actions
    already clipped and checked finite (:func:`clip_actions`; the chunks' ``action.clipped``
    fields are its views), and ``tk ... truncated`` are :func:`advance`'s outputs for the whole
    batch. Swarms are independent and every chunk writes only its own rows, so the result is
    bitwise that of the chunks one after another, for any number of threads.
    """
    for c in nb.prange(bounds.shape[0]):
        b0, b1 = bounds[c, 0], bounds[c, 1]
        advance(chunks[np.int64(c)], clipped[b0:b1], tk[b0:b1], sig[b0:b1], reward[b0:b1], icpt[b0:b1], reason[b0:b1],
                effort[b0:b1], terminated[b0:b1], truncated[b0:b1])


# ---------------------------------------------------------------------------------------------
# The step state: the subsystem structures, packed once
# ---------------------------------------------------------------------------------------------
PARTS = {
    "action": ACTION_LAYOUT,
    "plant": PLANT_LAYOUT,
    "actuators": ACTUATOR_LAYOUT,
    "disturbances": DISTURBANCE_LAYOUT,
    "sensing": SENSING_LAYOUT,
    "expert": EXPERT_LAYOUT,
    "signals": SIGNAL_LAYOUT,
}
"""The parts of :class:`StepState`, in order, and the :class:`~quadformation_env._structs.Layout`
of each."""


@structref.register
class StepStateType(FieldStructRef):
    """Numba type of :class:`StepState`."""


class StepState(structref.StructRefProxy):
    """The subsystem structures of :data:`PARTS` in one compiled object (:func:`pack_step_state`).

    They hold references to the core's arrays, which the kernel updates in place; passing it
    costs one unboxing instead of one per array (about 85 ns each). Scalars are copied in,
    so changing one (``residual_scale``, the safety layer) means packing that part again.
    """


structref.define_proxy(StepState, StepStateType, list(PARTS))


@nb.njit(cache=True)
def _pack(args):
    return StepState(*args)


def pack_step_state(parts: dict) -> StepState:
    """A :class:`StepState` of ``parts`` (one structure per name of :data:`PARTS`; no other)."""
    if set(parts) != set(PARTS):
        raise ValueError(f"pack_step_state: missing {sorted(set(PARTS) - set(parts))}, "
                         f"unknown {sorted(set(parts) - set(PARTS))}")
    return _pack(tuple(parts[k] for k in PARTS))


def pack_chunks(parts: dict, num_swarms: int, chunk: int) -> list[tuple[int, int, StepState]]:
    """``(b0, b1, StepState)`` for consecutive chunks of ``chunk`` swarms: every part's
    per-swarm fields as views ``[b0:b1]`` (:meth:`Layout.chunk`; the kernel's updates land in
    the full arrays), the rest as they are. Swarms are independent, so :func:`advance` on the
    chunks one after another gives bitwise the result of one call on the batch, with a
    chunk's state kept in cache over its control samples."""
    for k, layout in PARTS.items():
        layout.check_swarms(parts[k], num_swarms)
    if chunk >= num_swarms:
        return [(0, num_swarms, pack_step_state(parts))]
    return [(b0, min(b0 + chunk, num_swarms),
             pack_step_state({k: PARTS[k].chunk(parts[k], b0, b0 + chunk) for k in PARTS}))
            for b0 in range(0, num_swarms, chunk)]  # fmt: skip
