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
``gamma^T psi~ + [A^T w; 0]`` of ``controller.md`` §7.5, in N m per rad) have no gain to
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

import numpy as np

from .. import obs_layout as ol
from ..dynamics.vehicle import action_to_wrench, wrench_to_action
from .expert import NDIAG, STATE_SIZE, expert_kernel, expert_kernel_offset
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
        gains: :class:`ExpertGains` (default: ``controller.md`` §8).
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
        """``(B, N, 3)`` velocity offset added to the profile (``residual_velocity``), or None."""

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Re-initialise the swarms in ``mask`` (all if None) at their next call."""
        m = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.needs_init[m] = True
        self.applied[m] = 0.0
        if self.v_offset is not None:
            self.v_offset[m] = 0.0

    def _kernel(self, obs, applied, state, needs_init, mass, inertia, f_max, tau_max, wrench, flags, diag, rows):
        args = (state, needs_init, mass, inertia, f_max, tau_max, self.funnel, self.gain_array, self.dt,
                wrench, flags, diag)
        if self.v_offset is None:
            expert_kernel(obs, applied, *args)
        else:
            off = self.v_offset if rows is None else np.ascontiguousarray(self.v_offset[rows])
            expert_kernel_offset(obs, applied, off, *args)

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
        if applied_prev is not None:
            self.applied[...] = applied_prev
        nm = self._kernel_params
        mu = self.scale
        if rows is None:
            o = np.ascontiguousarray(obs[..., : self.width], dtype=np.float64)
            applied = self.applied if mu is None else self.applied / mu
            self._kernel(o, applied, self.state, self.needs_init, nm["mass"], nm["inertia"], nm["f_max"],
                         nm["tau_max"], self.wrench, self.flags, self.diag, None)
            if mu is not None:
                self.wrench *= mu
            self.needs_init[:] = False
            self.action = self._quantise(self.wrench, self.f_lim, self.tau_lim)
            self.applied = action_to_wrench(self.action, self.f_lim, self.tau_lim)
            return self.action
        idx = np.flatnonzero(rows)
        o = np.ascontiguousarray(obs[idx, :, : self.width], dtype=np.float64)
        state, wrench, flags, diag = self.state[idx], self.wrench[idx], self.flags[idx], self.diag[idx]
        applied = self.applied[idx] if mu is None else self.applied[idx] / mu[idx]
        self._kernel(o, applied, state, self.needs_init[idx], *(nm[k][idx] for k in
                     ("mass", "inertia", "f_max", "tau_max")), wrench, flags, diag, idx)
        if mu is not None:
            wrench *= mu[idx]
        self.state[idx], self.wrench[idx], self.flags[idx], self.diag[idx] = state, wrench, flags, diag
        self.needs_init[idx] = False
        self.action[idx] = self._quantise(wrench, self.f_lim[idx], self.tau_lim[idx])
        self.applied[idx] = action_to_wrench(self.action[idx], self.f_lim[idx], self.tau_lim[idx])
        return self.action

    @staticmethod
    def _quantise(wrench: np.ndarray, f_lim: np.ndarray, tau_lim: np.ndarray) -> np.ndarray:
        """The command in action units, clipped and rounded to float32 as an agent's action is."""
        return np.clip(wrench_to_action(wrench, f_lim, tau_lim), -1.0, 1.0).astype(np.float32).astype(np.float64)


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
