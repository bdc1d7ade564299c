"""``FormationSim``: the one batched core behind every env view. No Gymnasium import.

Arrays are ``(B swarms, N vehicles, ...)`` throughout. The ParallelEnv is the ``B = 1`` view
of this class and the VectorEnv the ``B``-swarm view; neither copies its logic.

One agent step (``step``) is ``M = agent_dt / control_dt`` control samples, each of
``control_dt / sim_dt`` fused RK4 physics steps (:func:`dynamics.integrate`) with the
command held. In ``wrench`` mode ``M = 1`` by default: the agent's action is the wrench. In
``residual`` mode the core hosts the expert (:mod:`quadformation_env.control`) and runs it
at every control sample on the same observations an agent would see; the applied wrench is
``clip(a_expert + residual_scale * a, -1, 1)`` in action units, with the residual ``a`` held
over the agent step. ``residual_velocity`` adds ``residual_scale * a`` (m/s) to the hosted
expert's velocity profile instead, and ``velocity`` replaces the profile by the command
``residual_scale * a`` (m/s, world frame) that the expert's thrust, attitude and tilt-barrier
loops then track. Every mode is a record of :data:`envs.modes.MODES`.

Action maps (per agent, ``a`` in ``[-1, 1]^4``, finite values outside are clipped; the
limits are the vehicles' *nominal* (declared) ones, so a box means the same for every
policy and every randomised plant)::

    wrench, residual:  f = (a_0 + 1) / 2 * f_max            (N, collective thrust along +b3)
                       tau_k = a_k * tau_max_k              (N m, body axes), k = 1, 2, 3
    ctbr:              f as above, Omega_des,k = a_k * max_rate_k   (rad/s, body axes; the
                       onboard rate loop of dynamics.actuators.RateController makes the torque)
    rotor:             omega_k^2 = (a_k + 1) / 2 * omega_max^2      (rotor k's thrust
                       (a_k + 1) / 2 * k_f omega_max^2; needs a motor model on every vehicle)
    residual_velocity: v_ref = vartheta + residual_scale * a   (m/s, world; a in [-1, 1]^3)
    velocity:          v_ref = residual_scale * a              (m/s, world; a in [-1, 1]^3)

Parameters: ``params`` are the nominal vehicle parameters (what the expert is given and
what the action maps use); ``plant`` are those of the simulated vehicles, per swarm, equal
to ``params`` unless the scenario has a ``Randomization`` (rewritten at every reset).

Realism options (all off in ``"paper"``; with all off the core runs the ideal-actuator
kernel :func:`dynamics.integrate`, bitwise the same as without the options): motor models, actuator
lag and latency, the ``ctbr``/``rotor`` actions, wind and drag
(:func:`dynamics.integrate_actuated`); model mismatch (``plant``); sensing delay and dropout
(:func:`envs.sensors.degrade`). The constraint signals are the same for every action mode:
evaluated on the true state after every physics step.

State: the arrays the compiled step reads and writes live in the subsystem structures of
:data:`envs.fused.PARTS` (plant, actuators, wind and disturbances, sensing, hosted expert,
task signals, built once from the scenario by their modules' ``create``; the action part,
which holds the mode's gain and the safety layer, packed again when a setter changes them),
read through :attr:`FormationSim.parts`. The core's attributes (``x``, ``t``, ``obs``,
``keys``, ``steps``, ``produced_wrench``, ...) are arrays of those structures themselves, so
writing into them is what the next step sees. A part that is off is its empty structure.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass
from types import MappingProxyType

import numba as nb
import numpy as np
from numba.typed import List as TypedList

from .. import _kernel_cache
from .. import obs_layout as ol
from .._arrays import real_array
from .._memory import check_memory
from .._validate import MAX_COUNT, NON_NEGATIVE, Integer, Real
from ..control.expert import expert_batch
from ..control.hosted import HostedExpert, empty_expert_args, funnel_violation
from ..control.safety import SafetyLayer
from ..dynamics import (
    actuator_state,
    disturbance_state,
    euler_zyx_to_rotation,
    plant_state,
    quaternion_to_rotation,
    rotation_to_quaternion,
    so3_exp,
    stack_vehicles,
)
from ..dynamics.vehicle import GRAVITY
from ..scenarios import CONSTRAINT_NAMES, Scenario, make_scenario
from . import action_state, sensing_state, signal_state
from .fused import (
    PARTS,
    advance,
    advance_chunks,
    clip_actions,
    clock_table,
    pack_chunks,
    setpoint,
)
from .modes import (
    ACTION_MODES,  # noqa: F401 (re-exported: envs.ACTION_MODES)
    DEFAULT_HOSTED_AGENT_DT,
    HOSTED_MODES,  # noqa: F401
    KIND_RESIDUAL_VELOCITY,
    KIND_VELOCITY,
    MODES,
    RESIDUAL_MODES,  # noqa: F401
)
from .modes import action_mode as mode_record
from .sensors import MEASURED_END, degrade, observe
from .signals import REWARD_TERMS, SIG_COSTS, SIG_MARGINS, SIG_SAFETY, SIG_TERMS

TERMINATION_REASONS = ("", "collision", "connectivity", "funnel", "overturn", "non_finite", "diverged")
"""Values of ``infos[agent]["termination_reason"]``; ``""`` while the episode runs or on truncation."""
_REASONS = np.array(TERMINATION_REASONS, dtype=object)
SIGNAL_KEYS = ("cost", *(f"cost_{k}" for k in CONSTRAINT_NAMES), *(f"margin_{k}" for k in CONSTRAINT_NAMES),
               *(f"reward_{k}" for k in REWARD_TERMS), "formation_error")
"""Per-agent float ``info`` entries (``StepResult.signals`` columns, laid out as ``envs.signals.SIG_*``);
the modes with a safety layer (``ActionMode.safety``) add ``safety_intervened`` and ``safety_amount``."""
assert (SIGNAL_KEYS.index("cost_collision"), SIGNAL_KEYS.index("margin_collision"),
        SIGNAL_KEYS.index("reward_formation"), len(SIGNAL_KEYS)) == (SIG_COSTS, SIG_MARGINS, SIG_TERMS, SIG_SAFETY)

_SAFETY_MODES = tuple(k for k, m in MODES.items() if m.safety)
DEFAULT_RESIDUAL_AGENT_DT = DEFAULT_HOSTED_AGENT_DT
"""Default agent step in the modes that host the expert, s (``envs.modes``)."""
DEFAULT_RESIDUAL_SCALE = MODES["residual"].scale
"""Default residual gain of ``residual`` mode, action units (a fraction of each actuator range)."""


def _compile_kernels() -> None:
    from .parallel import warm_up  # an expert rollout through the env: compiles every kernel it calls

    warm_up()


def _checked_threads(value) -> int:
    """``value`` as a thread count for :attr:`FormationSim.threads`, or a ValueError."""
    top = nb.config.NUMBA_NUM_THREADS
    if not (isinstance(value, (int, np.integer)) and not isinstance(value, bool) and 1 <= value <= top):
        raise ValueError(f"threads must be an integer from 1 to numba.config.NUMBA_NUM_THREADS = {top}, "
                         f"got {value!r}")
    return int(value)


_GENERATOR_BYTES = 1024
"""About what one ``numpy.random.Generator`` takes (the views keep one per swarm)."""
_MAX_SWARMS = 2**62
_MAX_STEPS = 2**62  # (int64 in the kernels)
_RESIDUAL_SCALE = Real(0.0, optional=True)


CHUNK_VEHICLES = 192
"""A batch of more than ``max(1, CHUNK_VEHICLES // N)`` swarms steps chunk by chunk of that
many (one call of the fused kernel each, :func:`envs.fused.pack_chunks`), so that a chunk's
state stays in cache over the control samples (bitwise the same results as one call on the
batch; ``benchmarks/bench_perf.py`` shows the effect at large B)."""


@dataclass
class StepResult:
    """What one batched step returns. All arrays have leading ``(B,)`` or ``(B, N)``."""

    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict[str, np.ndarray]
    signals: np.ndarray | None = None
    """``(B, N, len(FormationSim.signal_keys))`` the per-agent float entries of ``info`` as
    one array (``info[k]`` is the view ``signals[..., c]`` of key ``signal_keys[c]``; the
    array is that transposed view of a ``(S, B, N)`` block, so each ``info[k]`` is contiguous)."""


class FormationSim:
    """The batched formation-flight simulator.

    Args:
        scenario: The task (see :mod:`quadformation_env.scenarios`).
        num_swarms: ``B``.
        action_mode: One of :data:`envs.modes.ACTION_MODES` (``"wrench"``, ``"residual"``,
            ``"residual_velocity"``, ``"ctbr"``, ``"rotor"``, ``"velocity"``; module docstring).
        agent_dt: Agent step in s; a whole multiple of ``scenario.control_dt``. Default:
            ``control_dt``, :data:`DEFAULT_RESIDUAL_AGENT_DT` in the modes that host the expert.
        max_steps: Agent steps before truncation; default ``round(duration / agent_dt)``.
        residual_scale: The action's gain ``ActionMode.scale`` (``residual``: action units;
            ``residual_velocity``, ``velocity``: m/s per component); unused by the other modes.
        safety: The :class:`control.safety.SafetyLayer` of the modes that have one (``residual``,
            ``residual_velocity``; default ``SafetyLayer()``, on).
        expert_gains: :class:`quadformation_env.control.ExpertGains` for the hosted expert
            (default: the scenario's ``expert_gains`` overrides).
        threads: Threads that share the swarms of a step (default 1: the calling thread
            only). With ``threads > 1`` and more than one swarm, the batch is cut into at
            least ``threads`` chunks that numba's thread pool steps in parallel
            (:func:`envs.fused.advance_chunks`); the results are bitwise the same for any
            value. At most ``numba.config.NUMBA_NUM_THREADS``; settable.

    Attributes (beyond the batch state ``x``, ``t``, ``obs``):
        params: Nominal vehicle parameters ``(B, N, ...)``: ``mass``, ``inertia``,
            ``inertia_inv``, ``f_max``, ``tau_max`` (the expert's and the action maps').
        plant: The simulated vehicles' ``mass``, ``inertia``, ``inertia_inv`` (and, with
            actuator or air models on, ``mix``, ``lag``, ``drag_k``), per swarm; rewritten at
            reset under ``Scenario.randomization``.
        actuated: True when the actuator/air kernel runs (any realism option that acts on
            the plant is on).
        produced_wrench: ``(B, N, 4)`` the wrench the actuators gave at the end of the last
            control sample (``actuated`` only).
        sample_times, sample_effort, sample_torque_peak: ``(B, M)`` per control sample of the
            last agent step: its start time (s), the mean over agents of ``|applied action|^2``
            and the largest commanded ``|tau_k|`` (N m; wrench and residual modes).
        parts: The step state's subsystem structures by name (read-only mapping; their
            fields are the arrays the compiled step reads and writes).
        chunk_bounds: The ``(b0, b1)`` swarm ranges the step advances one compiled call each.
    """

    def __init__(
        self,
        scenario: Scenario,
        num_swarms: int = 1,
        *,
        action_mode: str = "wrench",
        agent_dt: float | None = None,
        max_steps: int | None = None,
        residual_scale: float | None = None,
        expert_gains=None,
        safety=None,
        threads: int = 1,
    ) -> None:
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
        _kernel_cache.compile_with_notice((advance, expert_batch), _compile_kernels)  # once per process
        mode = mode_record(action_mode)
        Integer(1, _MAX_SWARMS)("num_swarms", num_swarms)
        Real(0.0, lo_open=True, optional=True)("agent_dt", agent_dt)
        Integer(1, _MAX_STEPS, optional=True)("max_steps", max_steps)
        _RESIDUAL_SCALE("residual_scale", residual_scale)
        self.scenario = scenario
        self.num_swarms = b = int(num_swarms)
        self.n = n = scenario.n
        self.action_mode = action_mode
        self.mode = mode
        cdt = scenario.control_dt
        if agent_dt is not None and agent_dt > scenario.duration:
            raise ValueError(f"agent_dt = {agent_dt} s is longer than the episode (Scenario.duration = "
                             f"{scenario.duration} s)")
        if agent_dt is None:
            agent_dt = cdt if mode.default_agent_dt is None else max(cdt, mode.default_agent_dt)
        ratio = agent_dt / cdt
        if not (abs(ratio - round(ratio)) <= 1e-9 * ratio and round(ratio) >= 1):
            raise ValueError(
                f"agent_dt = {agent_dt} s must be a positive whole multiple of the scenario's control_dt = {cdt} s"
            )
        if round(ratio) > MAX_COUNT:
            raise ValueError(f"agent_dt = {agent_dt} s is {round(ratio)} control samples of {cdt} s; at most "
                             f"{MAX_COUNT} a step")
        self.samples_per_step = round(ratio)
        self.agent_dt = self.samples_per_step * cdt
        if max_steps is None:
            max_steps = max(1, round(scenario.duration / self.agent_dt))
        self.max_steps = int(max_steps)
        if residual_scale is None:
            residual_scale = 0.0 if mode.scale is None else mode.scale
        self._residual_scale = float(residual_scale)
        self.obs_dim = ol.obs_dim(scenario.graph.max_degree, with_expert=mode.hosts_expert)
        self.action_dim = mode.dim
        self.state_dim = 18 * n + 6 + 1
        per_swarm = self.memory_per_swarm(scenario, action_mode, self.samples_per_step)
        check_memory(b * per_swarm, f"{b} swarms of this configuration", per_swarm)

        # Vehicle parameters, (B, N, ...). params: nominal (the expert's and the action map's);
        # plant: the simulated vehicles', rewritten at reset under a Randomization.
        veh = stack_vehicles(scenario.vehicles)
        self.params = {k: np.ascontiguousarray(np.broadcast_to(v, (b,) + v.shape)) for k, v in veh.items()}
        self.nominal = self.params
        self.plant = {k: self.params[k].copy() for k in ("mass", "inertia", "inertia_inv")}
        if mode.needs_motors and not scenario.motors:
            raise ValueError(
                f"action_mode={action_mode!r} commands the four rotors and needs a motor model on every vehicle "
                "(VehicleParams.motor, e.g. dynamics.CRAZYFLIE or the 'crazyflie' scenario); this scenario's "
                "vehicles have ideal actuators: use 'wrench', 'residual' or 'ctbr'"
            )
        # Formation graph and neighbour slots.
        g = scenario.graph
        self.edges = g.edge_array.astype(np.int64)
        self.edge_d = g.distance_array.astype(np.float64)
        self.max_degree = k = g.max_degree
        self.slot_nbr = -np.ones((n, k), dtype=np.int64)
        self.slot_d = np.zeros((n, k))
        self.slot_edge = -np.ones((n, k), dtype=np.int64)
        edge_index = {tuple(e): idx for idx, e in enumerate(g.edges)}
        for i, nbrs in enumerate(g.neighbours):
            for s, j in enumerate(nbrs):
                e = edge_index[(min(i, j), max(i, j))]
                self.slot_nbr[i, s], self.slot_d[i, s], self.slot_edge[i, s] = j, self.edge_d[e], e
        # Incidence (N, E) for per-agent reduction of edge signals.
        self.incidence = np.zeros((n, len(self.edges)), dtype=bool)
        self.incidence[self.edges[:, 0], np.arange(len(self.edges))] = True
        self.incidence[self.edges[:, 1], np.arange(len(self.edges))] = True
        self.degree = self.incidence.sum(1)

        self.funnel = scenario.funnel.as_array()
        self._chunk = max(1, CHUNK_VEHICLES // n)
        self._threads = _checked_threads(threads)
        c = scenario.constraints
        self.limits = np.array([c.max_speed, c.max_rate])
        self.cos_tilt_limit = math.cos(math.radians(c.tilt_limit_deg))
        self.terminate_on = tuple(c.terminate_on)
        self._nominal_pose()
        self._samples = (np.zeros((b, self.samples_per_step + 1)), np.zeros((b, self.samples_per_step, 2)))
        self.signal_keys = SIGNAL_KEYS + (("safety_intervened", "safety_amount") if mode.safety else ())
        self.motors = scenario.motors
        self.actuated = actuator_state.needed(scenario, mode.actuator)
        self.wind = scenario.wind
        self._gusts = scenario.wind is not None and scenario.wind.has_gusts
        self.sensing = scenario.sensing
        self._sensing_on = not scenario.sensing.is_off
        self._create_parts()

        self.expert = None
        self._safety = None
        if mode.hosts_expert:
            self._check_start_in_funnel()
            self.expert = HostedExpert(self, expert_gains)
            if mode.kind == KIND_RESIDUAL_VELOCITY:
                self.expert.v_offset = np.zeros((b, n, 3))
            elif mode.kind == KIND_VELOCITY:  # the command replaces the profile: its weight is 0
                self.expert.v_offset = np.zeros((b, n, 4))
        if mode.safety is not None:
            self._safety = SafetyLayer() if safety is None else safety
            if not isinstance(self._safety, SafetyLayer):
                raise TypeError(f"safety must be a SafetyLayer, got {type(self._safety).__name__}")
            self._safety_it = np.zeros((b, n))
            self._safety_am = np.zeros((b, n))
        else:
            if safety is not None:
                raise ValueError(f"safety applies to the modes {_SAFETY_MODES}, not {action_mode!r}")
            self._safety_it = self._safety_am = np.zeros((b, n))  # (the kernel zeroes them; no columns read them)
        self._parts["expert"] = self.expert._arguments()[2] if self.expert is not None else empty_expert_args()
        self._fused_arguments()

    def _create_parts(self) -> None:
        """The step state's persistent subsystem structures (:data:`envs.fused.PARTS` but the
        action and the expert), each built by its module's ``create`` from the scenario, and
        the core's public attributes bound to their arrays (``x``, ``t``, ``phase``, ``keys``,
        ``counters``, ``noise``, ``obs``, ``steps``, ``done``, ``produced_wrench``). With
        actuators, ``plant`` gains the simulated actuator and air parameters
        (:func:`dynamics.actuator_state.plant_parameters`) and the core keeps the nominal hover
        point that :meth:`reset` restores (:func:`dynamics.actuator_state.hover_point`)."""
        sc, b, n, m = self.scenario, self.num_swarms, self.n, self.samples_per_step
        plant = plant_state.create(b, n, sc, self.plant, self.edges, self.edge_d, self.funnel, self.limits)
        self.x, self.t = plant.x, plant.t
        if self.actuated:
            self.plant.update(actuator_state.plant_parameters(b, sc, self.params))
            actuators = actuator_state.create(b, n, sc, self.params, self.plant, self.mode.actuator)
            self._hover_c, self._hover_u = actuator_state.hover_point(sc, self.params, self.mode.actuator)
            self.produced_wrench = actuators.produced
        else:
            actuators = actuator_state.empty()
        disturbances = disturbance_state.create(b, n, m, sc, actuators.air_velocity if self._gusts else None)
        self.phase = disturbances.phase
        sensing = sensing_state.create(b, n, sc, self.obs_dim, self.slot_nbr, self.slot_d)
        self.keys, self.counters, self.noise, self.obs = sensing.keys, sensing.counters, sensing.noise, sensing.obs
        signals = signal_state.create(b, m, sc, self.agent_dt, self.max_steps)
        self.steps, self.done = signals.steps, signals.done
        self._parts = {"plant": plant, "actuators": actuators, "disturbances": disturbances, "sensing": sensing,
                       "signals": signals}

    def _check_start_in_funnel(self) -> None:
        """Refuse a nominal initial state with an edge outside the funnel at t = 0, where the
        hosted expert's barrier is undefined (the ValueError names the edge and by how much)."""
        lower, upper = (float(v) for v in self.scenario.funnel.bounds(0.0))
        for (i, j), d in zip(self.edges, self.edge_d, strict=True):
            dist = float(np.linalg.norm(self._pos0[i] - self._pos0[j]))
            why = funnel_violation(int(i), int(j), dist, float(d), lower, upper)
            if why is not None:
                raise ValueError(why)

    @staticmethod
    def keywords() -> frozenset[str]:
        """The keyword arguments the constructor takes beyond ``scenario`` and ``num_swarms``
        (``action_mode``, ``agent_dt``, ...): what the views and the harness route to the core,
        every other keyword being a scenario override."""
        params = inspect.signature(FormationSim.__init__).parameters
        return frozenset(k for k, p in params.items() if p.kind is p.KEYWORD_ONLY)

    @classmethod
    def build(cls, scenario="paper", num_swarms: int = 1, **kwargs) -> FormationSim:
        """The core of ``make_scenario(scenario, **overrides)`` and ``num_swarms`` swarms: the
        keywords the constructor takes (:meth:`keywords`: ``action_mode``, ``agent_dt``, ...) go
        to it, every other one is a ``Scenario`` override (an unknown name raises ``TypeError``
        there). What every view and the harness build their core with."""
        core_kw = cls.keywords()
        sim = {k: v for k, v in kwargs.items() if k in core_kw}
        overrides = {k: v for k, v in kwargs.items() if k not in core_kw}
        return cls(make_scenario(scenario, **overrides), num_swarms, **sim)

    @staticmethod
    def memory_per_swarm(scenario: Scenario, action_mode: str = "wrench", samples_per_step: int = 1) -> int:
        """Bytes one swarm of ``scenario`` takes in a core and its env view (estimated).

        The arrays the core holds per swarm (state, parameters, the step's buffers and
        outputs, the realism options' and the hosted expert's), the observation and its
        copies, and the views' per-swarm random generator; ``tests/test_reliability.py``
        compares it with what ``tracemalloc`` measures. The arrays shared by the swarms are
        not counted.
        """
        n, e, k = scenario.n, len(scenario.graph.edges), scenario.graph.max_degree
        m, stages = samples_per_step, 2 * scenario.substeps + 1
        record = mode_record(action_mode)
        hosted = record.hosts_expert
        signals = len(SIGNAL_KEYS) + (2 if record.safety else 0)
        doubles = (
            42 * n  # nominal and plant parameters: mass, inertia and its inverse, thrust and torque limits
            + 13 * n + 8  # state; clock, steps, phase, keys, counters, status
            + 2 * n + 2 * e  # the integrator's extremes
            + m * stages + 7 * m + 4  # stage clocks, sample clocks and effort, target positions
            + 36 * n  # the step's buffers (actions, residual, applied, command, safety) and outputs
            + 2 * signals * n  # the step's signals and the views' copies
        )
        if scenario.disturbance.sinusoids() is None:  # tabulated at the stage times
            doubles += 6 * n * m * stages
        if actuator_state.needed(scenario, record.actuator):
            doubles += (62 + 4 * scenario.actuation.latency_steps) * n
        if hosted:  # states, diagnostics, command buffers and a float64 observation copy
            doubles += (140 + ol.obs_dim(k)) * n
        floats = 4 * ol.obs_dim(k, with_expert=hosted) * n  # observation, its copies, the spaces' bounds
        floats += scenario.sensing.delay_steps * n * (MEASURED_END + ol.SLOT_SIZE * k)
        return 8 * doubles + 4 * floats + _GENERATOR_BYTES

    @property
    def sample_times(self) -> np.ndarray:
        """``(B, M)`` start time of every control sample of the last agent step, s."""
        return self._samples[0][:, :-1]

    @property
    def sample_effort(self) -> np.ndarray:
        """``(B, M)`` mean over agents of ``|applied action|^2`` at every control sample of the last step."""
        return self._samples[1][..., 0]

    @property
    def sample_torque_peak(self) -> np.ndarray:
        """``(B, M)`` largest commanded ``|tau_k|`` (N m) at every control sample of the last step."""
        return self._samples[1][..., 1]

    @property
    def parts(self) -> MappingProxyType:
        """The subsystem structures of the compiled step's state, by name in
        :data:`envs.fused.PARTS` order, as a read-only mapping over the live structures. Their
        fields read as the arrays (or scalars) they hold; writing into an array is what the next
        step sees (the fields of each are documented beside its ``create``):

        - ``"action"`` (:class:`envs.action_state.ActionState`): the action map's kind, gain and
          nominal limits, the safety layer and the step's scratch; packed again when
          ``residual_scale``, ``safety``, ``chunk`` or ``threads`` change.
        - ``"plant"`` (:class:`dynamics.plant_state.PlantState`): the states ``x`` and clocks
          ``t``, the simulated masses and inertias, the formation geometry and the
          integrator's constraint outputs (``min_pair``, ``max_edge``, ``funnel_margin``,
          ``min_b3z``, ``status``).
        - ``"actuators"`` (:class:`dynamics.actuator_state.ActuatorState`): allocation, mixer,
          channel bounds and states, lag decay, latency ring, rate-loop gains, drag
          coefficients, air velocity, external wind force and the produced wrench; zero-length
          arrays unless ``actuated``.
        - ``"disturbances"`` (:class:`dynamics.disturbance_state.DisturbanceState`): the
          disturbance clock's ``phase`` and stage times, its table or sinusoids, and the wind
          gusts (zero-length without gusts).
        - ``"sensing"`` (:class:`envs.sensing_state.SensingState`): the random keys and
          counters, the noise, the neighbour slots, the observations ``obs`` and the delay ring
          (zero-length with ideal sensing).
        - ``"expert"`` (:class:`control.hosted.ExpertArgs`): the hosted expert's arguments
          (empty in the modes without one).
        - ``"signals"`` (:class:`envs.signal_state.SignalState`): target positions over the
          step, thresholds, reward weights (``envs.signals.W_*``), the terminating
          constraints, ``steps``, ``max_steps`` and ``done``.
        """
        return MappingProxyType(self._parts)

    @property
    def chunk_bounds(self) -> list[tuple[int, int]]:
        """The ``(b0, b1)`` swarm ranges of the chunks that :meth:`step` advances, one compiled
        call each (one range, ``(0, B)``, when the batch fits a chunk; see :attr:`chunk`,
        :attr:`threads`)."""
        return [(b0, b1) for b0, b1, _ in self._chunks]

    @property
    def residual_scale(self) -> float:
        """Residual gain of the residual modes (settable: the compiled step's arguments follow)."""
        return self._residual_scale

    @residual_scale.setter
    def residual_scale(self, value: float) -> None:
        NON_NEGATIVE("residual_scale", value)
        self._residual_scale = float(value)
        self._fused_arguments()

    @property
    def chunk(self) -> int:
        """Swarms per chunk of the fused step (default ``max(1, CHUNK_VEHICLES // N)``; settable,
        the results do not depend on it)."""
        return self._chunk

    @chunk.setter
    def chunk(self, value: int) -> None:
        if not (isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1):
            raise ValueError(f"chunk must be an integer >= 1, got {value!r}")
        self._chunk = int(value)
        self._fused_arguments()

    @property
    def threads(self) -> int:
        """Threads that step the swarms' chunks in parallel (1: serial; settable, the results
        do not depend on it)."""
        return self._threads

    @threads.setter
    def threads(self, value: int) -> None:
        self._threads = _checked_threads(value)
        self._fused_arguments()

    @property
    def safety(self) -> SafetyLayer | None:
        """The :class:`SafetyLayer` of a mode that has one (``ActionMode.safety``), else None (settable there)."""
        return self._safety

    @safety.setter
    def safety(self, value: SafetyLayer) -> None:
        if self.mode.safety is None:
            raise ValueError(f"safety applies to the modes {_SAFETY_MODES}, not {self.action_mode!r}")
        if not isinstance(value, SafetyLayer):
            raise TypeError(f"safety must be a SafetyLayer, got {type(value).__name__}")
        self._safety = value
        self._fused_arguments()

    # ------------------------------------------------------------------ realism
    def _update_lag(self, mask: np.ndarray) -> None:
        """The actuators' lag decay of the swarms in ``mask`` from their plant's lags."""
        self._parts["actuators"].lag_decay[mask] = actuator_state.lag_decay(self.plant["lag"][mask],
                                                                            self.scenario.sim_dt)

    def _reset_plant(self, bi: int, rng: np.random.Generator) -> None:
        """Draw swarm ``bi``'s plant (model mismatch) and wind (after the base draws) into the
        plant parameters and the actuator and disturbance structures."""
        sc = self.scenario
        rnd = sc.randomization
        if rnd is not None:
            d = rnd.draw(rng, self.n)
            self.plant["mass"][bi] = self.params["mass"][bi] * d["mass"]
            sq = np.sqrt(d["inertia"])
            j = sq[:, :, None] * self.params["inertia"][bi] * sq[:, None, :]
            self.plant["inertia"][bi] = j
            self.plant["inertia_inv"][bi] = np.linalg.inv(j)
            if self.actuated:
                if self.motors:
                    self._parts["actuators"].mixer[bi] = np.stack([
                        v.motor.mixer(v.motor.k_f * fk, v.motor.k_m * fm)
                        for v, fk, fm in zip(sc.vehicles, d["k_f"], d["k_m"], strict=True)
                    ])
                if d["lag"] is not None:
                    self.plant["lag"][bi] = d["lag"]
        if sc.wind is not None:
            mean, gust, force = sc.wind.draw(rng, self.n)
            ac = self._parts["actuators"]
            ac.external_force[bi] = force
            ac.air_velocity[bi] = mean + gust
            if self._gusts:  # what the step's gust update starts from
                di = self._parts["disturbances"]
                di.wind_mean[bi], di.gust[bi] = mean, gust

    # ------------------------------------------------------------------ reset
    def reset(self, rngs: list[np.random.Generator], mask: np.ndarray | None = None) -> np.ndarray:
        """Reset the swarms in ``mask`` (all if None) drawing from their own generators.

        Args:
            rngs: One generator per swarm (``len == B``); only those of reset swarms are used.
            mask: ``(B,)`` bool.

        Returns:
            The observation buffer ``(B, N, D)`` float32 (rows not reset are unchanged).
        """
        b = self.num_swarms
        if not (isinstance(rngs, (list, tuple)) and len(rngs) == b
                and all(isinstance(g, np.random.Generator) for g in rngs)):
            raise ValueError(f"reset needs a list of B = {b} numpy Generators, one per swarm")
        if mask is None:
            mask = np.ones(b, dtype=bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (b,) or mask.dtype != bool:
                raise ValueError(f"reset mask must be a ({b},) bool array (one flag per swarm), got "
                                 f"shape {mask.shape} dtype {mask.dtype}")
        ini = self.scenario.initial
        idx = np.flatnonzero(mask)
        for bi in idx:  # only at reset: per-swarm generators keep rows independent of B
            rng = rngs[bi]
            self.x[bi] = 0.0
            self.x[bi, :, 0:3] = self._pos0
            if ini.position_jitter > 0:
                self.x[bi, :, 0:3] += rng.uniform(-ini.position_jitter, ini.position_jitter, size=self._pos0.shape)
            if ini.random_tilt_deg is None:
                self.x[bi, :, 6:10] = self._quat0
            else:
                tilt = math.radians(ini.random_tilt_deg) + 0.0  # (no -0.0: numpy's uniform refuses it)
                self.x[bi, :, 6:10] = rotation_to_quaternion(_random_upright(rng, self.n, tilt))
            self.phase[bi] = rng.uniform(0.0, self.scenario.disturbance_phase_range) if (
                self.scenario.disturbance_phase_range > 0
            ) else 0.0
            self.keys[bi] = np.uint64(rng.integers(0, 2**63 - 1, dtype=np.int64))
            if self.actuated or self.scenario.randomization is not None:
                self._reset_plant(bi, rng)
        if self.actuated:
            self._update_lag(mask)
            ac = self._parts["actuators"]
            ac.channels[mask] = self._hover_c
            ac.latency_ring[mask] = self._hover_u[None, :, None, :]
            ac.latency_pos[mask] = 0
            ac.produced[mask] = 0.0
            if self._gusts:
                self._parts["disturbances"].gust_counters[mask] = 0
        if self._sensing_on:
            self._parts["sensing"].ring_pos[mask] = 0
        self.t[mask] = 0.0
        self.steps[mask] = 0
        self.counters[mask] = 0
        self.done[mask] = False
        self._observe(mask)
        if self.expert is not None:
            self.expert.reset(mask)
            self.expert.command(self.obs, rows=mask)
        return self.obs

    # ------------------------------------------------------------------ step
    def check_actions(self, actions: np.ndarray) -> np.ndarray:
        """Validate ``(B, N, action_dim)`` actions; return them as float64, clipped to ``[-1, 1]``.

        Raises:
            ValueError: wrong shape, a dtype that cannot be cast to float, NaN or inf; the
                message names the swarm and agent.
        """
        a = self._as_actions(actions)
        out = np.empty(a.shape)
        self._raise_if_not_finite(a, clip_actions(a, out))
        return out

    def _as_actions(self, actions) -> np.ndarray:
        a = real_array(actions, "actions")
        want = (self.num_swarms, self.n, self.action_dim)
        if a.shape != want:
            raise ValueError(f"actions must have shape {want}, got {a.shape}")
        if not (a.flags.c_contiguous and a.flags.writeable):  # the one layout the kernel is compiled for
            a = np.array(a, order="C")
        return a

    def _raise_if_not_finite(self, a: np.ndarray, bad: int) -> None:
        if bad >= 0:
            bi, i = divmod(bad, self.n)
            raise ValueError(f"action of agent quad_{i} (swarm {bi}) is not finite: {a[bi, i].tolist()}")

    def step(self, actions: np.ndarray) -> StepResult:
        """Advance every swarm by one agent step.

        Swarms already done are stepped too (their results are meaningless until reset);
        the views reset them. ``actions`` is validated first; nothing changes if it fails.
        The ``M`` control samples run in one compiled call (:func:`envs.fused.advance`),
        which also evaluates sinusoidal disturbances and ``Target`` trajectories; the Python
        work per step does not grow with ``M``, ``B`` or ``N`` beyond the vectorised tables of
        a disturbance or target of another kind.
        """
        a = self._as_actions(actions)  # clipped (and checked finite) by the kernel before anything changes
        sc, b, n, m = self.scenario, self.num_swarms, self.n, self.samples_per_step
        tk = np.empty((b, m + 1))
        tab_dist, tab_target = self._tabulated
        if tab_dist or tab_target:  # tabulate what the kernel cannot
            di = self._parts["disturbances"]
            times, table = di.stage_times, di.table
            clock_table(self.t, self.phase, sc.control_dt, di.stage_offsets, tk, times)
            if tab_dist:
                table[...] = sc.disturbance(times.reshape(b, -1), n).reshape(table.shape)
            if tab_target:
                self._parts["signals"].target_positions[...] = sc.target.position(tk[:, 1:])
        block = np.empty((len(self.signal_keys), b, n))  # info[k] = block[c], contiguous
        sig = block.transpose(1, 2, 0)
        reward = np.empty((b, n))
        icpt = np.empty(b)
        code = np.empty(b, dtype=np.int64)
        effort = np.empty((b, m, 2))
        terminated, truncated = np.empty(b, dtype=bool), np.empty(b, dtype=bool)
        if len(self._chunks) == 1:
            bad = advance(self._chunks[0][2], a, tk, sig, reward, icpt, code, effort, terminated, truncated)
        else:  # every action checked first, so that a bad one changes nothing
            clipped = self._parts["action"].clipped
            bad = clip_actions(a, clipped)
            if bad < 0 and self._chunk_list is not None:  # threads > 1
                before = nb.get_num_threads()  # the calling thread's setting, restored after
                nb.set_num_threads(self._threads)
                try:
                    advance_chunks(self._chunk_list, self._chunk_bounds, clipped, tk, sig, reward, icpt, code,
                                   effort, terminated, truncated)
                finally:
                    nb.set_num_threads(before)
            elif bad < 0:
                for b0, b1, args in self._chunks:
                    c = clipped[b0:b1]
                    advance(args, c, tk[b0:b1], sig[b0:b1], reward[b0:b1], icpt[b0:b1], code[b0:b1], effort[b0:b1],
                            terminated[b0:b1], truncated[b0:b1])
        self._raise_if_not_finite(a, bad)
        self._samples = (tk, effort)
        # (one row per key by construction; strict=True costs ~1 us over a numpy array)
        info = dict(zip(self.signal_keys, block))  # noqa: B905
        info["interception_error"] = icpt
        info["termination_reason"] = _REASONS[code]
        info["time"] = self.t.copy()
        if self.expert is not None:
            info["expert_flags"] = self.expert.flags.copy()
        return StepResult(self.obs, reward, terminated, truncated, info, sig)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        # compiled objects over this instance's arrays: packed again from their fields
        del state["_chunks"], state["_chunk_list"]
        state["_parts"] = {k: v.fields for k, v in self._parts.items() if k not in ("action", "expert")}
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._parts = {k: PARTS[k].pack(fields) for k, fields in state["_parts"].items()}
        self._parts["expert"] = self.expert._arguments()[2] if self.expert is not None else empty_expert_args()
        self._fused_arguments()

    def _nominal_pose(self) -> None:
        """The initial state's fixed part, computed once: the nominal positions ``(N, 3)`` (m,
        world) and attitudes as unit quaternions ``(N, 4)`` after the overturn clip, which
        :meth:`reset` copies (it draws only the position jitter and random tilts)."""
        ini = self.scenario.initial
        self._pos0 = np.asarray(ini.positions, dtype=np.float64).copy()
        self._quat0 = rotation_to_quaternion(ini.nominal_rotations())

    def _fused_arguments(self) -> None:
        """The action part of the step state (:class:`envs.action_state.ActionState`: the
        action mode's gain, the nominal action-map limits and the safety layer, which the
        setters change), which of the disturbance and the target the step's Python side
        tabulates, and the :class:`~envs.fused.StepState` of every chunk of swarms
        (:func:`envs.fused.pack_chunks`: a chunk holds views of the parts' arrays, which are
        updated in place and never rebound)."""
        sc, b, n = self.scenario, self.num_swarms, self.n
        p, sf = self.params, self.safety
        if self.actuated:
            max_rate = np.array(sc.actuation.rate_loop.max_rate, dtype=np.float64)
            c_hi_cmd = self._parts["actuators"].channel_max
        else:
            max_rate, c_hi_cmd = np.zeros(3), np.zeros((b, n, 4))
        safety = None
        if sf is not None and sf.enabled:
            c = sc.constraints
            safety = (sf.h_ref if self.mode.safety == "wrench" else sf.tau, c.collision_distance, c.sensing_range)
        self._parts["action"] = action_state.create(b, n, self.action_dim, self.mode.kind, self.samples_per_step,
                                                    sc.control_dt, self.residual_scale,
                                                    (p["f_max"], p["tau_max"], max_rate, c_hi_cmd), safety,
                                                    self._safety_it, self._safety_am)
        if tuple(self._parts) != tuple(PARTS):  # (once, before anyone reads the mapping: PARTS' order)
            self._parts = {k: self._parts[k] for k in PARTS}
        # what the step's Python side tabulates: a disturbance or target the kernel does not evaluate
        self._tabulated = (self._parts["disturbances"].table.shape[1] > 0, self._parts["signals"].target_kind < 0)
        chunk = self._chunk if self._threads == 1 else min(self._chunk, -(-b // self._threads))
        self._chunks = pack_chunks(self._parts, b, chunk)  # one chunk, the whole batch, when B <= chunk
        self._chunk_list = self._chunk_bounds = None
        if self._threads > 1 and len(self._chunks) > 1:  # advance_chunks' arguments
            self._chunk_list = TypedList([args for _, _, args in self._chunks])
            self._chunk_bounds = np.array([(b0, b1) for b0, b1, _ in self._chunks], dtype=np.int64)

    def command(self, applied: np.ndarray) -> np.ndarray:
        """The setpoint ``(B, N, 4)`` of clipped actions ``applied`` in the action mode's units.

        ``wrench``/``residual``: ``[f, tau]`` (N, N m); ``ctbr``: ``[f, Omega_des]`` (N, rad/s);
        ``rotor``: squared rotor speeds (rad^2/s^2). The maps use the nominal limits.
        """
        applied = real_array(applied, "applied actions")
        if not (applied.shape[:2] == (self.num_swarms, self.n) and applied.ndim == 3 and applied.shape[2] in (3, 4)):
            raise ValueError(f"applied actions must have shape ({self.num_swarms}, {self.n}, 3 or 4), "
                             f"got {applied.shape}")
        out = np.empty((self.num_swarms, self.n, 4))
        a = np.zeros(out.shape)
        a[..., : applied.shape[2]] = applied
        act = self._parts["action"]
        setpoint(self.mode.kind, a, act.thrust_max, act.torque_max, act.rate_max, act.channel_max, out)
        return out

    def hover_action(self) -> np.ndarray:
        """``(B, N, 4)`` actions that hold the *nominal* vehicles at hover in this action mode.

        ``ActionMode.hover``: ``"thrust"`` (``wrench``, ``ctbr``): thrust ``m g``, no torque /
        zero body rates; ``"rotor"``: each rotor a quarter of ``m g`` (with the nominal
        allocation); ``"zero"``: the zero action (the residual modes: the expert; ``velocity``:
        a zero velocity command). ``(B, N, action_dim)``.
        """
        p = self.params
        a = np.zeros((self.num_swarms, self.n, self.action_dim))
        if self.mode.hover == "thrust":
            a[..., 0] = 2.0 * p["mass"] * GRAVITY / p["f_max"] - 1.0
        elif self.mode.hover == "rotor":
            a[:] = 2.0 * self._hover_c / self._parts["actuators"].channel_max - 1.0
        return a

    def rotor_speeds(self) -> np.ndarray:
        """``(B, N, 4)`` rotor speeds, rad/s (the square roots of the actuator channels); motor models only."""
        if not (self.actuated and self.motors):
            raise ValueError("rotor_speeds() needs a motor model on the vehicles (VehicleParams.motor)")
        return np.sqrt(np.maximum(self._parts["actuators"].channels, 0.0))

    def _observe(self, mask: np.ndarray | None) -> None:
        tp = self.scenario.target.position(self.t)
        if mask is None:
            observe(self.x, tp, self.t, self.keys, self.counters, self.noise, self.slot_nbr, self.slot_d,
                    self.scenario.leader, self.funnel, self.obs)
        else:
            idx = np.flatnonzero(mask)
            obs, counters = self.obs[idx], self.counters[idx]
            observe(np.ascontiguousarray(self.x[idx]), np.ascontiguousarray(tp[idx]), self.t[idx], self.keys[idx],
                    counters, self.noise, self.slot_nbr, self.slot_d, self.scenario.leader, self.funnel, obs)
            self.obs[idx] = obs
            self.counters[idx] = counters
        if self._sensing_on:
            rows = np.ones(self.num_swarms, dtype=bool) if mask is None else mask
            fill = np.zeros(self.num_swarms, dtype=bool) if mask is None else mask
            se = self._parts["sensing"]
            degrade(self.obs, rows, fill, se.ring, se.ring_pos, self.keys, self.counters, float(self.sensing.dropout),
                    self.max_degree)

    # ------------------------------------------------------------------ state
    def state(self) -> np.ndarray:
        """Global state ``(B, 18 N + 7)``, float64.

        Vehicle-major, 18 numbers per vehicle in agent order: position (3, m, W), velocity
        (3, m/s, W), rotation matrix body-to-world (9, row-major), body rates (3, rad/s, B);
        then the target's position (3) and velocity (3); then the time t (s).
        """
        b, n = self.num_swarms, self.n
        out = np.empty((b, self.state_dim))
        veh = np.concatenate(
            [self.x[..., 0:6], quaternion_to_rotation(self.x[..., 6:10]).reshape(b, n, 9), self.x[..., 10:13]], -1
        )
        out[:, : 18 * n] = veh.reshape(b, 18 * n)
        out[:, 18 * n : 18 * n + 3] = self.scenario.target.position(self.t)
        out[:, 18 * n + 3 : 18 * n + 6] = self.scenario.target.velocity(self.t)
        out[:, -1] = self.t
        return out


def _random_upright(rng: np.random.Generator, n: int, max_tilt: float) -> np.ndarray:
    """``n`` random attitudes: tilt uniform in ``[0, max_tilt]``, uniform direction and yaw."""
    tilt = rng.uniform(0.0, max_tilt, n)
    az = rng.uniform(-np.pi, np.pi, n)
    yaw = rng.uniform(-np.pi, np.pi, n)
    axis = np.stack([-np.sin(az), np.cos(az), np.zeros(n)], -1)
    r_tilt = so3_exp(axis * tilt[:, None])
    r_yaw = euler_zyx_to_rotation(np.stack([np.zeros(n), np.zeros(n), yaw], -1))
    return r_tilt @ r_yaw
