"""Scenario configuration: frozen dataclasses, validated on construction.

A :class:`Scenario` fixes everything about a task: vehicles, formation graph, leader,
initial-state distribution, target, disturbance, sensor noise, funnel, constraints, reward
weights, time steps and episode length, and the realism options (actuators, model
mismatch, wind, sensing delay and dropout), every one off by default. Derive variants with
:func:`dataclasses.replace` or by keyword through
:func:`quadformation_env.scenarios.make_scenario`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from .._validate import BOUNDED, NON_NEGATIVE, POSITIVE, Array, Integer, Interval, Real, check_fields
from ..dynamics.actuators import Actuation
from ..dynamics.disturbances import NO_DISTURBANCE, Disturbance
from ..dynamics.funnel import funnel_bounds_at
from ..dynamics.rotations import euler_zyx_to_rotation
from ..dynamics.vehicle import GRAVITY, VehicleParams
from ..dynamics.wind import Wind
from ..formation.graph import FormationGraph
from .targets import Target

CONSTRAINT_NAMES = ("collision", "connectivity", "funnel", "overturn")

__all__ = [
    "CONSTRAINT_NAMES",
    "Constraints",
    "Funnel",
    "InitialState",
    "Randomization",
    "RewardWeights",
    "Scenario",
    "SensorNoise",
    "Sensing",
    "clip_tilt",
]
"""Names of the constraint signals; ``infos[agent]["cost_<name>"]`` for each."""


@dataclass(frozen=True)
class Funnel:
    """Prescribed-performance funnel on ``l_ij = |p_i - p_j|^2 - d_ij^2`` (``docs/controller.md`` §4).

    ``L(t) = -[(L0 - L_inf) e^{-a t} + L_inf]`` and ``U(t) = (U0 - U_inf) e^{-a t} + U_inf``,
    in m^2 (evaluated by :mod:`quadformation_env.dynamics.funnel`). Requires
    ``0 < L_inf <= L0 < min d_ij^2`` and ``0 < U_inf <= U0``.
    """

    L0: float = 0.91
    L_inf: float = 0.2
    U0: float = 399.0
    U_inf: float = 0.2
    a: float = 0.1

    def __post_init__(self) -> None:
        check_fields(self, L0=POSITIVE, L_inf=POSITIVE, U0=POSITIVE, U_inf=POSITIVE, a=NON_NEGATIVE)
        if not (0 < self.L_inf <= self.L0):
            raise ValueError(f"Funnel needs 0 < L_inf <= L0, got L_inf={self.L_inf}, L0={self.L0}")
        if not (0 < self.U_inf <= self.U0):
            raise ValueError(f"Funnel needs 0 < U_inf <= U0, got U_inf={self.U_inf}, U0={self.U0}")

    def as_array(self) -> np.ndarray:
        """``(L0, L_inf, U0, U_inf, a)`` as float64 for the kernels."""
        return np.array([self.L0, self.L_inf, self.U0, self.U_inf, self.a], dtype=np.float64)

    def bounds(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(L(t), U(t))`` in m^2, arrays of the shape of ``t`` (s); the kernels' own
        :func:`~quadformation_env.dynamics.funnel.funnel_bounds`, element by element."""
        t = np.asarray(t, dtype=np.float64)
        lower, upper = funnel_bounds_at(self.as_array(), np.ascontiguousarray(t.ravel()))
        return lower.reshape(t.shape), upper.reshape(t.shape)

    def scaled(self, factor: float) -> Funnel:
        """The funnel for distances scaled by ``factor`` (bounds on ``l`` scale by ``factor^2``)."""
        f2 = factor * factor
        return Funnel(self.L0 * f2, self.L_inf * f2, self.U0 * f2, self.U_inf * f2, self.a)


@dataclass(frozen=True)
class SensorNoise:
    """Gaussian measurement noise on what agents observe, never on the true state (``docs/controller.md`` §8).

    Drawn once per control sample. Each vehicle's position gets ``N(0, pos^2 / 2)`` per
    component, so relative positions carry ``pos`` per component and agree between agents;
    each agent's target measurement gets its own ``N(0, target^2)``; the attitude is
    ``R_meas = R Exp(att n)``, ``n ~ N(0, I3)`` (body side); velocity and body rates are
    additive.

    Attributes:
        pos: Relative-position std per component, m. vel: Velocity std, m/s.
        att: Attitude std, rad. rate: Body-rate std, rad/s. target: Target-measurement std, m.
    """

    pos: float = 0.01
    vel: float = 0.01
    att: float = 0.002
    rate: float = 0.005
    target: float = 0.01

    def __post_init__(self) -> None:
        check_fields(self, **dict.fromkeys(("pos", "vel", "att", "rate", "target"), NON_NEGATIVE))

    @classmethod
    def off(cls) -> SensorNoise:
        """No noise at all."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def is_off(self) -> bool:
        return self.pos == self.vel == self.att == self.rate == self.target == 0.0


@dataclass(frozen=True)
class InitialState:
    """Initial-state distribution of the swarm.

    The nominal state is ``positions`` (``(N, 3)``, m, world) at rest, attitudes from ZYX
    ``euler`` angles (``(N, 3)``, rad; any range). A vehicle that starts overturned
    (``b3_z <= 0``, outside the controller's domain) is re-tilted to ``overturn_clip_deg``
    keeping its tilt direction and yaw (``docs/controller.md`` §8: the paper's vehicle 2 starts at
    104.5 degrees and is clipped to 80; vehicles 1 and 3 keep 75.5 and 82.4);
    ``overturn_clip_deg=None`` keeps the attitudes as given (the paper's printed initial
    condition, a failure case). Randomisation at each reset, drawn from the env's
    generator: a uniform position offset in ``[-position_jitter, position_jitter]^3`` per
    vehicle, and, when ``random_tilt_deg`` is set, a fresh attitude with tilt uniform in
    ``[0, random_tilt_deg]``, uniform tilt direction and uniform yaw (replacing ``euler``).
    """

    positions: tuple[tuple[float, float, float], ...]
    euler: tuple[tuple[float, float, float], ...] | None = None
    overturn_clip_deg: float | None = 80.0
    position_jitter: float = 0.0
    random_tilt_deg: float | None = None

    def __post_init__(self) -> None:
        check_fields(self, positions=Array(BOUNDED, (None, 3)), euler=Array(BOUNDED, (None, 3), optional=True),
                     overturn_clip_deg=Real(0.0, 90.0, lo_open=True, hi_open=True, optional=True),
                     position_jitter=NON_NEGATIVE, random_tilt_deg=Real(0.0, 90.0, hi_open=True, optional=True))
        if self.euler is not None and np.shape(self.euler) != np.shape(self.positions):
            raise ValueError("InitialState.euler must have the same (N, 3) shape as positions")

    @property
    def n(self) -> int:
        return len(self.positions)

    def nominal_rotations(self) -> np.ndarray:
        """``(N, 3, 3)`` initial attitudes after the overturn clip."""
        if self.euler is None:
            return np.broadcast_to(np.eye(3), (self.n, 3, 3)).copy()
        if self.overturn_clip_deg is None:
            return euler_zyx_to_rotation(np.asarray(self.euler, dtype=np.float64))
        return clip_tilt(np.asarray(self.euler, dtype=np.float64), math.radians(self.overturn_clip_deg))


def clip_tilt(euler: np.ndarray, max_tilt: float) -> np.ndarray:
    """Rotations from ZYX ``euler`` ``(N, 3)``; overturned ones re-tilted to ``max_tilt`` rad.

    Only attitudes with ``b3_z <= 0`` change. They keep yaw ``psi`` and the horizontal
    direction of the thrust axis, following ``docs/controller.md`` §6: ``w = Rz(psi)^T b3``,
    ``phi = -asin(w_y)``, ``theta = atan2(w_x, w_z)``.
    """
    r = euler_zyx_to_rotation(euler)
    out = r.copy()
    for k in range(len(r)):
        psi = euler[k, 2]
        b3 = r[k][:, 2]
        c, s = math.cos(psi), math.sin(psi)
        w = np.array([c * b3[0] + s * b3[1], -s * b3[0] + c * b3[1], b3[2]])
        if w[2] > 0.0:
            continue
        h = math.hypot(w[0], w[1])
        direction = w[:2] / h if h > 1e-12 else np.array([1.0, 0.0])
        w = np.array([*(math.sin(max_tilt) * direction), math.cos(max_tilt)])
        phi = -math.asin(w[1])
        theta = math.atan2(w[0], w[2])
        out[k] = euler_zyx_to_rotation(np.array([phi, theta, psi]))
    return out


@dataclass(frozen=True)
class Constraints:
    """Thresholds of the constraint signals checked on the true state every physics step.

    Attributes:
        collision_distance: ``d_c``, m: any pair closer is a collision (all pairs).
        sensing_range: ``R_c``, m: an edge longer is a connectivity loss.
        tilt_limit_deg: Overturn when the tilt exceeds this (or ``b3_z <= 0``).
        terminate_on: Which of ``CONSTRAINT_NAMES`` end the episode (a termination, never a
            truncation). Numerical failure always terminates.
        max_speed: Divergence guard on ``|v|``, m/s. max_rate: on ``|Omega|``, rad/s.
    """

    collision_distance: float = 0.3
    sensing_range: float = 20.0
    tilt_limit_deg: float = 85.0
    terminate_on: tuple[str, ...] = ("collision", "overturn")
    max_speed: float = 1.0e3
    max_rate: float = 1.0e3

    def __post_init__(self) -> None:
        check_fields(self, collision_distance=POSITIVE, sensing_range=POSITIVE,
                     tilt_limit_deg=Real(0.0, 90.0, lo_open=True), max_speed=POSITIVE, max_rate=POSITIVE)
        if not 0 < self.collision_distance < self.sensing_range:
            raise ValueError("Constraints need 0 < collision_distance < sensing_range")
        unknown = set(self.terminate_on) - set(CONSTRAINT_NAMES)
        if unknown:
            raise ValueError(f"Constraints.terminate_on has unknown names {sorted(unknown)}; use {CONSTRAINT_NAMES}")


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the per-agent reward: a survival rate minus bounded penalty rates, per second.

    At every agent step of length ``dt`` (s), agent ``i`` receives

    ``r_i = dt * (alive - formation * phi(e_i / formation_scale) - s_i * target * phi(|p_L - p_T| / target_scale)
    - control * |a_i|^2 / A - cost * min(cost_i, 1)) - P * [the episode terminated in this step]``

    with ``phi(x) = min(log(1 + x) / log(1001), 1)``: 0 for no error, 1 at 1000 times the
    scale and beyond, logarithmic between, so halving an error is worth about the same
    whether it is the start's metres or the steady state's millimetres. ``e_i`` is the mean over the
    agent's edges of ``|e_ij| = ||p_i - p_j| - d_ij|`` (m), the target term shared by the team
    (``p_L`` the leader's position; ``s_i`` is 1 for the leader and ``target_share`` for a
    follower, 1 by default), ``a_i`` the agent's action in action units (``A`` its
    dimension) and ``cost_i`` its total constraint cost of the step. Every rate lies in
    ``[alive - (formation + target + control + cost), alive]`` (``[0, 1]`` with the defaults),
    and multiplying by ``dt`` makes a return an integral over time: the same flight has the
    same return at any agent step.

    ``P = termination * T * (formation + target + control + cost)``, ``T`` the episode's time
    limit (``max_steps * agent_dt``), is charged once when a constraint that ends the episode
    (collision, overturn by default), a non-finite or a diverged state ends it. With
    ``termination >= 1`` and ``alive >= 0`` an episode cut short always returns less than
    any episode that reaches the time limit, however badly it flies: crashing never pays.
    The Safety-Gymnasium cost signals (``infos[agent]["cost_*"]``) are reported unchanged
    beside the reward.
    """

    formation: float = 0.4
    target: float = 0.4
    control: float = 0.05
    cost: float = 0.15
    alive: float = 1.0
    formation_scale: float = 0.01
    """Formation error scale ``s`` (m): the penalty is ``phi(e / s)``, full at ``1000 s`` = 10 m."""
    target_scale: float = 0.1
    """Interception error scale (m): full penalty at 100 m."""
    termination: float = 1.0
    """Termination penalty as a multiple of the largest loss a full episode can accumulate."""
    target_share: float = 1.0
    """The followers' share of the target term, in ``[0, 1]``: 1, the team shares it; 0, the
    leader's reward alone carries it (a follower does not steer the leader, and the shared term
    is noise in its own reward)."""

    @property
    def penalty_rate(self) -> float:
        """The largest penalty rate, ``formation + target + control + cost`` (1/s)."""
        return self.formation + self.target + self.control + self.cost

    def termination_penalty(self, horizon: float) -> float:
        """``P`` for an episode time limit of ``horizon`` s."""
        return self.termination * horizon * self.penalty_rate

    def __post_init__(self) -> None:
        """Weights are finite numbers in ``[0, 1e6]``, the error scales lengths in ``(0, 1e6]`` (m),
        ``target_share`` a fraction in ``[0, 1]``."""
        check_fields(self, **{f.name: POSITIVE if f.name.endswith("_scale") else NON_NEGATIVE
                              for f in fields(self) if f.name != "target_share"},
                     target_share=Real(0.0, 1.0))


@dataclass(frozen=True)
class Randomization:
    """Model mismatch: the plant's parameters drawn per vehicle per episode; the expert keeps the nominal ones.

    At every reset each vehicle's plant gets, from the swarm's generator, uniform draws in
    the ranges below (factors multiply the vehicle's nominal value). Draw order per swarm,
    always all of them (so changing one range never shifts the others): mass ``(N,)``,
    inertia ``(N, 3)``, ``k_f`` ``(N,)``, ``k_m`` ``(N,)``, lag ``(N,)``.

    Attributes:
        mass: Factor range on the mass, e.g. ``(0.7, 1.3)`` for +-30 %.
        inertia: Factor range per principal body axis, drawn independently per axis:
            ``J_plant = S J S`` with ``S = diag(sqrt(s_x), sqrt(s_y), sqrt(s_z))`` (a diagonal
            ``J`` scales entry by entry; ``J_plant`` stays symmetric positive definite).
        k_f: Factor range on the rotors' thrust coefficient (needs a motor model).
        k_m: Factor range on the rotors' drag coefficient (needs a motor model).
        lag: Absolute range ``(lo, hi)`` of the actuator time constant, s: the motor's
            ``time_constant`` with a motor model, the wrench lag without; None keeps the
            vehicle's nominal lag.
    """

    mass: tuple[float, float] = (1.0, 1.0)
    inertia: tuple[float, float] = (1.0, 1.0)
    k_f: tuple[float, float] = (1.0, 1.0)
    k_m: tuple[float, float] = (1.0, 1.0)
    lag: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        factors = Interval(POSITIVE)  # e.g. (0.7, 1.3) for +-30 %
        check_fields(self, mass=factors, inertia=factors, k_f=factors, k_m=factors,
                     lag=Interval(NON_NEGATIVE, optional=True))
        for name in ("mass", "inertia", "k_f", "k_m", "lag"):
            if getattr(self, name) is not None:  # (+ 0.0: no -0.0, which numpy's uniform takes as below 0.0)
                object.__setattr__(self, name, tuple(float(x) + 0.0 for x in getattr(self, name)))

    @property
    def motor_constants(self) -> bool:
        """True when ``k_f`` or ``k_m`` is randomised."""
        return self.k_f != (1.0, 1.0) or self.k_m != (1.0, 1.0)

    def draw(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """One swarm's draws (the order of the class docstring): factors and lags, each ``(n,)`` or ``(n, 3)``."""
        out = {
            "mass": rng.uniform(*self.mass, size=n),
            "inertia": rng.uniform(*self.inertia, size=(n, 3)),
            "k_f": rng.uniform(*self.k_f, size=n),
            "k_m": rng.uniform(*self.k_m, size=n),
        }
        lag = rng.uniform(*(self.lag or (0.0, 0.0)), size=n)
        out["lag"] = lag if self.lag is not None else None
        return out


@dataclass(frozen=True)
class Sensing:
    """Measurement delay and neighbour dropout (the noise levels are :class:`SensorNoise`).

    Attributes:
        delay_steps: Measurement delay in whole control samples (``control_dt`` each), >= 0:
            an agent's measured quantities (own velocity, attitude, rates, target, neighbour
            slots) at sample ``k`` are those of sample ``k - delay_steps``; its clock (time,
            funnel bounds) is not delayed. The first samples of an episode repeat the
            measurement of ``t = 0``.
        dropout: Probability ``p`` in ``[0, 1)`` that a neighbour's relative measurement is
            lost at a sample, independently per agent, slot and sample: the slot's mask and
            numbers are set to 0 (as an empty slot). The expert skips a masked slot (it drops
            that edge's term from its formation law for the sample).
    """

    delay_steps: int = 0
    dropout: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self, delay_steps=Integer(), dropout=Real(0.0, 1.0, hi_open=True))

    @property
    def is_off(self) -> bool:
        return self.delay_steps == 0 and self.dropout == 0.0


_TIME_STEP = Real(1e-6, 1.0)
"""The rule of ``Scenario.sim_dt`` and ``control_dt``: 1 us to 1 s (at most 1e6 physics steps a sample)."""


@dataclass(frozen=True)
class Scenario:
    """One task: everything the simulator needs, validated on construction.

    Attributes:
        name: Registry name.
        vehicles: One :class:`VehicleParams` per vehicle (heterogeneous swarms allowed).
        graph: The formation graph (edges, desired distances).
        leader: Index of the leader (the vehicle that intercepts the target).
        initial: Initial-state distribution.
        target: Target trajectory.
        disturbance: External force and torque model.
        sensor_noise: Measurement noise on observations.
        funnel: Prescribed-performance funnel on every edge.
        constraints: Constraint thresholds and which terminate.
        reward: Reward weights.
        sim_dt: Physics (RK4) step, s.
        control_dt: Control sample, s: the agent step in ``wrench`` mode, and the rate at
            which the env runs the hosted expert in residual modes. Must be a whole multiple of
            ``sim_dt``.
        duration: Episode length, s (``max_steps = duration / agent step`` unless overridden).
        disturbance_phase_range: Each swarm's disturbance clock is offset at reset by a time
            drawn uniformly from ``[0, disturbance_phase_range)`` s (0: no randomisation; the
            paper's wind has period pi s).
        actuation: Command latency and the body-rate loop of ``action_mode="ctbr"``
            (per-vehicle rotors and lags are on ``VehicleParams``).
        randomization: Model mismatch drawn per episode (None: the plant is the nominal
            vehicle).
        wind: Air velocity, gusts and constant wind force (None: still air).
        sensing: Measurement delay and neighbour dropout.
        expert_gains: ``ExpertGains`` field overrides recommended for this scenario, as
            ``((name, value), ...)`` (plain data: scenarios do not import the controller).
            ``ExpertPolicy`` and the hosted expert use ``ExpertGains(**dict(expert_gains))``
            when no gains are passed.
        expert_reference: The vehicle the expert's gains are tuned for (e.g.
            ``PAPER_VEHICLE``), or None. When set, the expert controls the dynamically similar
            vehicle of this mass and inertia scale and its wrench is scaled back
            (``control.hosted``): how the paper's controller flies a 28 g vehicle.
    """

    name: str
    vehicles: tuple[VehicleParams, ...]
    graph: FormationGraph
    leader: int
    initial: InitialState
    target: Target = field(default_factory=Target)
    disturbance: Disturbance = NO_DISTURBANCE
    sensor_noise: SensorNoise = field(default_factory=SensorNoise)
    funnel: Funnel = field(default_factory=Funnel)
    constraints: Constraints = field(default_factory=Constraints)
    reward: RewardWeights = field(default_factory=RewardWeights)
    sim_dt: float = 1e-3
    control_dt: float = 2e-3
    duration: float = 60.0
    disturbance_phase_range: float = 0.0
    actuation: Actuation = field(default_factory=Actuation)
    randomization: Randomization | None = None
    wind: Wind | None = None
    sensing: Sensing = field(default_factory=Sensing)
    expert_gains: tuple[tuple[str, object], ...] = ()
    expert_reference: VehicleParams | None = None

    def __post_init__(self) -> None:
        check_fields(self, sim_dt=_TIME_STEP, control_dt=_TIME_STEP, duration=POSITIVE,
                     disturbance_phase_range=NON_NEGATIVE)
        for name, cls in (("graph", FormationGraph), ("initial", InitialState), ("sensor_noise", SensorNoise),
                          ("funnel", Funnel), ("constraints", Constraints), ("reward", RewardWeights),
                          ("disturbance", Disturbance)):
            if not isinstance(getattr(self, name), cls):
                raise TypeError(f"Scenario.{name} must be a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        n = self.graph.n
        if len(self.vehicles) != n:
            raise ValueError(f"Scenario {self.name!r}: {len(self.vehicles)} vehicles for a {n}-vertex formation graph")
        if not all(isinstance(v, VehicleParams) for v in self.vehicles):
            raise TypeError("Scenario.vehicles must be a tuple of VehicleParams")
        if not Integer(0, n - 1).accepts(self.leader):
            raise ValueError(f"Scenario.leader = {self.leader!r} is out of range for {n} vehicles (0..{n - 1})")
        if self.initial.n != n:
            raise ValueError(f"Scenario.initial has {self.initial.n} positions for {n} vehicles")
        ratio = self.control_dt / self.sim_dt
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ValueError(
                f"Scenario.sim_dt = {self.sim_dt} s does not divide control_dt = {self.control_dt} s "
                f"(ratio {ratio:.6g}); choose control_dt a whole multiple of sim_dt"
            )
        d_min = min(self.graph.distances)
        if not self.funnel.L0 < d_min**2:
            raise ValueError(
                f"Scenario.funnel.L0 = {self.funnel.L0} must be below the smallest d_ij^2 = {d_min**2:.4g} m^2 "
                "of graph.distances (the lower funnel wall sqrt(d^2 - L0) must be a positive distance)"
            )
        self.graph.validate()
        self.disturbance.check_vehicles(n)
        self._validate_realism()

    def _validate_realism(self) -> None:
        for name, cls in (("actuation", Actuation), ("sensing", Sensing)):
            if not isinstance(getattr(self, name), cls):
                raise TypeError(f"Scenario.{name} must be a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        if self.randomization is not None and not isinstance(self.randomization, Randomization):
            raise TypeError("Scenario.randomization must be a Randomization or None")
        if self.wind is not None and not isinstance(self.wind, Wind):
            raise TypeError("Scenario.wind must be a Wind or None")
        motors = [v.motor is not None for v in self.vehicles]
        if any(motors) and not all(motors):
            raise ValueError(
                f"Scenario {self.name!r}: vehicles {[i for i, m in enumerate(motors) if not m]} have no motor model "
                "while others do; give every vehicle a MotorModel or none"
            )
        rnd = self.randomization
        if rnd is not None:
            if rnd.motor_constants and not all(motors):
                raise ValueError(
                    "Scenario.randomization randomises k_f / k_m, which needs a motor model on every vehicle "
                    "(VehicleParams.motor); set k_f=k_m=(1.0, 1.0) or add motors"
                )
            for i, v in enumerate(self.vehicles):
                capacity = v.motor.max_collective_thrust * rnd.k_f[0] if v.motor is not None else v.f_max
                heaviest = v.mass * rnd.mass[1] * GRAVITY
                if not heaviest < capacity:
                    raise ValueError(
                        f"Scenario.randomization.mass upper factor {rnd.mass[1]} makes vehicle {i} weigh "
                        f"{heaviest:.4g} N, more than its thrust limit {capacity:.4g} N: it could not hover; lower it"
                    )
        if self.wind is not None and self.wind.has_air_velocity and not any(v.drag_area > 0 for v in self.vehicles):
            raise ValueError(
                "Scenario.wind sets an air velocity, but no vehicle has a drag area, so it would have no effect; "
                "set VehicleParams.drag_area (C_d A, m^2) or use Wind.force_range for a velocity-independent force"
            )
        if not isinstance(self.expert_gains, tuple) or not all(
            isinstance(p, tuple) and len(p) == 2 and isinstance(p[0], str) for p in self.expert_gains
        ):
            raise TypeError("Scenario.expert_gains must be a tuple of (field name, value) pairs")
        if self.expert_reference is not None and not isinstance(self.expert_reference, VehicleParams):
            raise TypeError("Scenario.expert_reference must be a VehicleParams or None")

    @property
    def motors(self) -> bool:
        """True when the vehicles have motor models (then all of them do)."""
        return self.vehicles[0].motor is not None

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return self.graph.n

    @property
    def substeps(self) -> int:
        """Physics steps per control sample."""
        return round(self.control_dt / self.sim_dt)
