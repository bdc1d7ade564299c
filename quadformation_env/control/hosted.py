"""The expert run batched over ``(B, N)`` on observation arrays: shared by the policy and the env.

:class:`BatchedExpert` owns the controller's internal states and calls
:func:`~quadformation_env.control.expert.expert_kernel` once per control sample on the
observation rows an agent sees. Its command leaves in action units, quantised to float32
exactly as an agent's action is, so the expert acting through the action interface
(``ExpertPolicy`` in wrench mode) and the expert hosted by the env (residual modes) apply
bit-identical wrenches.

The expert is always given the *nominal* vehicle parameters (``core.params``: the
scenario's declared vehicles), never the randomised plant's (``core.plant``), and acts
through the nominal action map, so model mismatch is something it has to cope with.

Dynamic similarity (``Scenario.expert_reference``): the expert's gains are tuned for the
paper's 8.2 kg vehicle, and some of its terms (the Lyapunov cross terms
``gamma^T psi~ + [A^T w; 0]`` of ``docs/controller.md`` §7.5, in N m per rad) have no gain to
rescale them. For a vehicle of another size the expert can instead control the dynamically
similar vehicle of the reference's mass and inertia scale: the kernel is given
``m_v = m / mu_f`` and ``J_v = J / mu_tau`` with ``mu_f = m / m_ref`` and
``mu_tau = tr J / tr J_ref``, limits and the applied wrench divided the same way, and its
thrust and torques are multiplied back by ``mu_f`` and ``mu_tau``. The plant equations
divided by these factors are exactly those of the virtual vehicle (with scaled
disturbances), so the closed loop is the one the gains were tuned for. Diagnostics
(``diag``) are then in the virtual vehicle's units.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba.experimental import structref

from .. import obs_layout as ol
from .._arrays import kernel_array
from .._structs import FieldStructRef, Layout, StateProxy
from .expert import NDIAG, NGAINS, STATE_SIZE, expert_batch
from .gains import ExpertGains


def similarity_scale(scenario, nominal: dict) -> np.ndarray | None:
    """``(B, N, 4)`` wrench factors ``(mu_f, mu_tau, mu_tau, mu_tau)`` of ``Scenario.expert_reference``, or None."""
    ref = getattr(scenario, "expert_reference", None)
    if ref is None:
        return None
    mu_f = np.asarray(nominal["mass"], dtype=np.float64) / ref.mass
    mu_tau = np.trace(np.asarray(nominal["inertia"], dtype=np.float64), axis1=-2, axis2=-1) / np.trace(
        np.asarray(ref.inertia, dtype=np.float64))
    return np.ascontiguousarray(np.stack([mu_f, mu_tau, mu_tau, mu_tau], -1))


def funnel_violation(i: int, j: int, dist: float, d: float, lower: float, upper: float) -> str | None:
    """Why edge ``i``-``j`` at distance ``dist`` (desired ``d``, m) lies outside the funnel
    ``lower < l < upper`` on ``l = dist^2 - d^2`` (m^2), where the expert's barrier is undefined
    (``docs/controller.md`` §4); None when it lies inside."""
    ell = dist * dist - d * d
    if lower < ell < upper:
        return None
    d_lo, d_up = math.sqrt(max(d * d + lower, 0.0)), math.sqrt(d * d + upper)
    by = d_lo - dist if ell <= lower else dist - d_up
    return (f"funnel infeasible at t = 0 for edge quad_{min(i, j)}-quad_{max(i, j)}: distance {dist:.3f} m lies "
            f"outside the funnel ({d_lo:.3f}, {d_up:.3f}) m by {by:.3f} m; the expert's barrier is undefined there "
            "(docs/controller.md §4). Move the initial positions or widen Funnel.L0 / Funnel.U0")


def scenario_gains(scenario) -> ExpertGains:
    """The expert gains recommended for ``scenario``: ``ExpertGains(**dict(scenario.expert_gains))``.

    Raises:
        ValueError: ``Scenario.expert_gains`` names a field ``ExpertGains`` does not have (or
            an invalid value); the message names the scenario.
    """
    overrides = dict(getattr(scenario, "expert_gains", ()) or ())
    try:
        return ExpertGains(**overrides)
    except TypeError as exc:
        raise ValueError(
            f"Scenario {scenario.name!r}.expert_gains {sorted(overrides)}: {exc}; ExpertGains fields are "
            f"{list(ExpertGains.field_names())}"
        ) from None


class BatchedExpert:
    """Internal states and one call per control sample for ``B`` swarms of ``N`` vehicles.

    Args:
        num_swarms, n: Batch shape.
        max_degree: Neighbour slots ``K`` of the observation layout.
        nominal: The vehicle parameters the expert believes: ``mass (B, N)``,
            ``inertia (B, N, 3, 3)``, ``f_max (B, N)``, ``tau_max (B, N, 3)``.
        action_limits: ``(f_max (B, N), tau_max (B, N, 3))`` of the env's action map.
        funnel: ``(5,)`` funnel parameters. dt: Control period, s.
        gains: :class:`ExpertGains` (default: ``docs/controller.md`` §8).
        scale: ``(B, N, 4)`` dynamic-similarity factors (:func:`similarity_scale`), or None.
    """

    def __init__(self, num_swarms, n, max_degree, nominal, action_limits, funnel, dt, gains=None, scale=None):
        self.gains = ExpertGains() if gains is None else gains
        if not isinstance(self.gains, ExpertGains):
            raise TypeError(f"expert gains must be ExpertGains, got {type(self.gains).__name__}")
        self.gain_array = self.gains.as_array()
        self.dt = float(dt)
        self.width = ol.obs_dim(max_degree)
        self.nominal = {k: np.ascontiguousarray(nominal[k], dtype=np.float64)
                        for k in ("mass", "inertia", "f_max", "tau_max")}
        self.scale = None if scale is None else np.ascontiguousarray(scale, dtype=np.float64)
        self._kernel_params = self.nominal
        if self.scale is not None:  # the dynamically similar vehicle the kernel controls
            mu_f, mu_t = self.scale[..., 0], self.scale[..., 1]
            nm = self.nominal
            self._kernel_params = {
                "mass": nm["mass"] / mu_f, "inertia": np.ascontiguousarray(nm["inertia"] / mu_t[..., None, None]),
                "f_max": nm["f_max"] / mu_f, "tau_max": np.ascontiguousarray(nm["tau_max"] / self.scale[..., 1:]),
            }
        self.f_lim, self.tau_lim = action_limits
        self.funnel = np.ascontiguousarray(funnel, dtype=np.float64)
        shape = (num_swarms, n)
        self.state = np.zeros(shape + (STATE_SIZE,))
        self.needs_init = np.ones(num_swarms, dtype=bool)
        self.applied = np.zeros(shape + (4,))
        self.wrench = np.zeros(shape + (4,))
        self.action = np.zeros(shape + (4,))
        self.flags = np.zeros(shape, dtype=np.int64)
        self.diag = np.zeros(shape + (NDIAG,))
        self.v_offset: np.ndarray | None = None
        """The external velocity input of :func:`control.expert.expert_kernel_offset`, or None:
        ``(B, N, 3)`` an offset added to the profile (``residual_velocity``), ``(B, N, 4)`` with
        the profile's weight in the last column (0: ``velocity``, the command replaces it)."""
        self._rest = None  # see _arguments (built at the first call)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Re-initialise the swarms in ``mask`` (all if None) at their next call."""
        m = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.needs_init[m] = True
        self.applied[m] = 0.0
        if self.v_offset is not None:
            self.v_offset[m, :, :3] = 0.0  # the velocity (the profile's weight stays)

    def __call__(self, obs: np.ndarray, applied_prev: np.ndarray | None = None,
                 rows: np.ndarray | None = None) -> np.ndarray:
        """The expert's command at this sample, in action units ``(B, N, 4)`` float64.

        Args:
            obs: ``(B, N, D)`` observation rows (float32 or float64; extra columns ignored).
            applied_prev: Physical wrench applied over the previous sample; default: the
                previous command as the env applies it.
            rows: ``(B,)`` bool: advance only these swarms (a partial reset); the others keep
                their states, commands and applied wrenches untouched.
        """
        shape = self.state.shape[:2]
        obs = kernel_array(obs, "observations", shape + ((self.width, self.width + ol.EXPERT_SIZE),),
                           (np.float32, np.float64))
        if rows is not None:
            rows = kernel_array(rows, "rows", shape[:1], (np.bool_,))
        if applied_prev is not None:
            self.applied[...] = kernel_array(applied_prev, "applied_prev", shape + (4,))
        if rows is None:
            expert_sample_packed(self._arguments()[2], obs)
            return self.action
        idx = np.flatnonzero(rows)
        args = dict(zip(SAMPLE_ARGS, self.sample_args(obs), strict=True))
        for k in SAMPLE_ARGS:
            if k not in _SHARED and args[k].shape[0]:  # empty: no offset / no scale
                args[k] = np.ascontiguousarray(args[k][idx])
        expert_sample(*args.values())
        for k in _OUTPUTS:
            getattr(self, k)[idx] = args[k]
        return self.action

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_rest"] = None  # holds a compiled object over this instance's arrays: rebuilt when needed
        return state

    def sample_args(self, obs: np.ndarray) -> tuple:
        """The arguments of :func:`expert_sample` (named in :data:`SAMPLE_ARGS`) for all ``B``
        swarms on ``obs``; the fused step kernel of the env passes the same arrays."""
        return (obs,) + self._arguments()[1]

    def _arguments(self) -> tuple:
        """``(v_offset, expert_sample's arguments after obs, the same packed in an ExpertArgs)``,
        built once and again only when ``v_offset`` is replaced."""
        rest = self._rest
        if rest is None or rest[0] is not self.v_offset:
            nm = self._kernel_params
            shape = self.state.shape[:2]
            off = self.v_offset if self.v_offset is not None else _NO_OFFSET
            mu = self.scale if self.scale is not None else _NO_SCALE
            args = (self.applied, mu, off, self.state, self.needs_init, nm["mass"], nm["inertia"], nm["f_max"],
                    nm["tau_max"], self.funnel, self.gain_array, self.dt, self.f_lim, self.tau_lim,
                    np.zeros(shape + (self.width,)), np.zeros(shape + (4,)), self.wrench, self.flags, self.diag,
                    self.action)
            packed = EXPERT_LAYOUT.pack(dict(zip(EXPERT_FIELDS, args, strict=True)))
            rest = self._rest = (self.v_offset, args, packed)
        return rest


_NO_OFFSET = np.zeros((0, 0, 3))
_NO_SCALE = np.zeros((0, 0, 4))
SAMPLE_ARGS = ("obs", "applied", "mu", "v_offset", "state", "needs_init", "mass", "inertia", "f_max", "tau_max",
               "funnel", "gains", "dt", "f_lim", "tau_lim", "obs64", "scaled", "wrench", "flags", "diag", "action")
"""Names of :func:`expert_sample`'s arguments, in order (``BatchedExpert.sample_args``)."""
_SHARED = frozenset(("funnel", "gains", "dt"))  # the rest lead with B
_READ_ONLY = frozenset(("mu", "mass", "inertia", "f_max", "tau_max", "funnel", "gains", "f_lim", "tau_lim"))
_OUTPUTS = ("applied", "state", "needs_init", "wrench", "flags", "diag", "action")  # written; BatchedExpert attributes


@nb.njit(cache=True, error_model="numpy")
def expert_sample(obs, applied, mu, v_offset, state, needs_init, mass, inertia, f_max, tau_max, funnel, gains, dt,
                  f_lim, tau_lim, obs64, scaled, wrench, flags, diag, action, euler=True):  # fmt: skip
    """One control sample of the expert for every swarm, in place: the command in action units.

    ``obs`` (B, N, D) rows are copied to float64 (``obs64``, the first ``obs64.shape[2]``
    columns); ``applied`` (B, N, 4) is the wrench applied over the previous sample and
    receives the wrench of the new command as the env's action map makes it; ``mu``
    (B, N, 4) the dynamic-similarity factors or an empty array; ``v_offset`` the
    velocity input (``BatchedExpert.v_offset``) or an empty array; ``mass ... tau_max`` the parameters of
    the vehicle the kernel controls; ``f_lim, tau_lim`` the action map's limits. Writes
    ``wrench``, ``flags``, ``diag``, ``action`` (clipped, rounded to float32 as an agent's
    action is, stored as float64) and clears ``needs_init``. ``euler`` false skips the
    diagnostics' desired roll and pitch (:func:`~quadformation_env.control.expert.expert_batch`).
    """
    nb_, n, width = obs64.shape
    if obs.shape[0] != nb_ or obs.shape[1] != n or obs.shape[2] < width:
        raise ValueError("expert_sample: obs must have shape (B, N, D) with at least the expert's D columns")
    scale = mu.shape[0] > 0
    for b in range(nb_):
        for i in range(n):
            for c in range(width):
                obs64[b, i, c] = obs[b, i, c]
            for c in range(4):
                scaled[b, i, c] = applied[b, i, c] / mu[b, i, c] if scale else applied[b, i, c]
    expert_batch(obs64, scaled, v_offset, state, needs_init, mass, inertia, f_max, tau_max, funnel, gains, dt, wrench,
                 flags, diag, euler)
    for b in range(nb_):
        needs_init[b] = False
        for i in range(n):
            w = wrench[b, i]
            if scale:
                for c in range(4):
                    w[c] *= mu[b, i, c]
            a0 = min(max(2.0 * w[0] / f_lim[b, i] - 1.0, -1.0), 1.0)
            action[b, i, 0] = np.float64(np.float32(a0))
            applied[b, i, 0] = 0.5 * (action[b, i, 0] + 1.0) * f_lim[b, i]
            for c in range(3):
                ac = min(max(w[1 + c] / tau_lim[b, i, c], -1.0), 1.0)
                action[b, i, 1 + c] = np.float64(np.float32(ac))
                applied[b, i, 1 + c] = action[b, i, 1 + c] * tau_lim[b, i, c]


EXPERT_FIELDS = {
    "applied": "(B, N, 4)",  # the wrench applied over the previous sample, N and N m
    "mu": "(B, N, 4)",  # dynamic-similarity factors (similarity_scale); B = 0: none
    "v_offset": "(B, N, 3)",  # the velocity input (BatchedExpert.v_offset; (B, N, 4) in velocity); B = 0: none
    "state": "(B, N, S)",  # the controller's internal states (control.expert.STATE_SIZE)
    "needs_init": "(B,)",  # bool: initialise the swarm's states at the next sample
    "mass": "(B, N)",  # mass of the vehicle the kernel controls, kg
    "inertia": "(B, N, 3, 3)",  # its inertia, kg m^2
    "f_max": "(B, N)",  # its thrust limit, N
    "tau_max": "(B, N, 3)",  # its torque limits, N m
    "funnel": "(5,)",  # funnel parameters
    "gains": "(G,)",  # ExpertGains.as_array
    "dt": "scalar",  # control sample, s
    "f_lim": "(B, N)",  # the action map's thrust limit, N
    "tau_lim": "(B, N, 3)",  # the action map's torque limits, N m
    "obs64": "(B, N, D)",  # scratch: the observation rows as float64
    "scaled": "(B, N, 4)",  # scratch: the applied wrench in the controlled vehicle's units
    "wrench": "(B, N, 4)",  # out: the commanded wrench, N and N m
    "flags": "(B, N)",  # int64 out: the controller's flags
    "diag": "(B, N, NDIAG)",  # out: diagnostics (control.expert.NDIAG)
    "action": "(B, N, 4)",  # out: the command in action units (float32 values)
}  # fmt: skip
"""The fields of :class:`ExpertArgs` with their shapes: :func:`expert_sample`'s arguments after ``obs``."""
assert tuple(EXPERT_FIELDS) == SAMPLE_ARGS[1:]


@structref.register
class ExpertArgsType(FieldStructRef):
    """Numba type of :class:`ExpertArgs`."""


class ExpertArgs(StateProxy):
    """:data:`EXPERT_FIELDS` in one compiled object: a call unboxes it once instead of 20
    arrays; the env's step state (``envs.fused.StepState``) holds it as its expert part
    (:func:`empty_expert_args` in the modes that do not host the expert)."""


structref.define_proxy(ExpertArgs, ExpertArgsType, list(EXPERT_FIELDS))


@nb.njit(cache=True)
def _pack_expert(args):
    return ExpertArgs(*args)


EXPERT_LAYOUT = Layout(EXPERT_FIELDS, read_only=_READ_ONLY, pack=_pack_expert)


@nb.njit(cache=True, inline="always")
def hosts_expert(e):
    """Whether ``e`` (an :class:`ExpertArgs`) is a real expert, not :func:`empty_expert_args`."""
    return e.action.shape[0] > 0


def empty_expert_args() -> ExpertArgs:
    """The expert part of a step that hosts no expert: zero-length arrays."""
    z = np.zeros
    return EXPERT_LAYOUT.pack({
        "applied": z((0, 0, 4)), "mu": z((0, 0, 4)), "v_offset": z((0, 0, 3)), "state": z((0, 0, STATE_SIZE)),
        "needs_init": z(0, dtype=bool), "mass": z((0, 0)), "inertia": z((0, 0, 3, 3)), "f_max": z((0, 0)),
        "tau_max": z((0, 0, 3)), "funnel": z(5), "gains": z(NGAINS), "dt": 0.0, "f_lim": z((0, 0)),
        "tau_lim": z((0, 0, 3)), "obs64": z((0, 0, 1)), "scaled": z((0, 0, 4)), "wrench": z((0, 0, 4)),
        "flags": z((0, 0), dtype=np.int64), "diag": z((0, 0, NDIAG)), "action": z((0, 0, 4)),
    })


@nb.njit(cache=True, error_model="numpy")
def expert_sample_packed(e, obs):
    """:func:`expert_sample` of ``obs`` with its other arguments from ``e`` (:class:`ExpertArgs`)."""
    expert_sample(obs, e.applied, e.mu, e.v_offset, e.state, e.needs_init, e.mass, e.inertia, e.f_max, e.tau_max,
                  e.funnel, e.gains, e.dt, e.f_lim, e.tau_lim, e.obs64, e.scaled, e.wrench, e.flags, e.diag,
                  e.action)


class HostedExpert(BatchedExpert):
    """The expert inside the env core (residual action modes).

    The core calls :meth:`command` after every observation; it writes the command into the
    observation's expert block (``obs_layout.EXPERT``: the last 4 entries, action units) and
    keeps it in ``last_action``. The core sets ``applied`` to the wrench it actually applied
    (expert plus residual, saturated) before the next call.
    """

    def __init__(self, core, gains=None):
        p = core.params  # nominal: never the randomised plant's
        gains = scenario_gains(core.scenario) if gains is None else gains
        super().__init__(core.num_swarms, core.n, core.max_degree, p, (p["f_max"], p["tau_max"]),
                         core.funnel, core.scenario.control_dt, gains, similarity_scale(core.scenario, p))

    @property
    def last_action(self) -> np.ndarray:
        return self.action

    def command(self, obs: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Run the expert on ``obs`` (in place: its expert block receives the command).

        ``rows`` restricts the call to some swarms (the ones a partial reset restarts).
        """
        self(obs, rows=rows)
        if rows is None:
            obs[..., -ol.EXPERT_SIZE :] = self.action
        else:
            obs[rows, :, -ol.EXPERT_SIZE :] = self.action[rows]
