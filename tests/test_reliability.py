"""Reliability: configuration errors at construction, faults, fuzzing, determinism, processes."""

from __future__ import annotations

import dataclasses
import importlib
import os
import pickle
import pkgutil
import subprocess
import sys
import types

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numba.core.registry import CPUDispatcher

import quadformation_env as qf
from quadformation_env.dynamics import NO_DISTURBANCE, VehicleParams
from quadformation_env.envs import TERMINATION_REASONS
from quadformation_env.formation import FormationGraph
from quadformation_env.formation.graph import NonRigidFormationError, UnrealisableFormationError
from quadformation_env.scenarios import Constraints, Funnel, InitialState, SensorNoise, Target

PAPER = qf.make_scenario("paper")


# ----------------------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    ("change", "error", "pattern"),
    [
        (dict(leader=3), ValueError, r"leader = 3 is out of range.*0\.\.2"),
        (dict(leader=-1), ValueError, "leader"),
        (dict(sim_dt=0.0015), ValueError, "does not divide control_dt"),
        (dict(control_dt=0.0025), ValueError, "does not divide control_dt"),
        (dict(duration=-1.0), ValueError, "positive"),
        (dict(funnel=Funnel(L0=1.2, L_inf=0.2)), ValueError, r"funnel\.L0 = 1\.2 must be below the smallest d_ij\^2"),
        (dict(vehicles=(PAPER.vehicles[0],) * 2), ValueError, "2 vehicles for a 3-vertex"),
    ],
)
def test_scenario_errors_name_the_field(change, error, pattern):
    with pytest.raises(error, match=pattern):
        dataclasses.replace(PAPER, **change)


def test_non_rigid_and_unrealisable_formations_are_rejected_with_reasons():
    square = FormationGraph(4, ((0, 1), (1, 2), (2, 3), (0, 3)), (1.0,) * 4)
    with pytest.raises(NonRigidFormationError, match=r"rank \d+, needs 3n-6 = 6"):
        square.validate()
    bad_triangle = FormationGraph(3, ((0, 1), (0, 2), (1, 2)), (1.0, 1.0, 3.0))
    with pytest.raises(UnrealisableFormationError, match="triangle"):
        bad_triangle.validate()
    with pytest.raises(UnrealisableFormationError):
        dataclasses.replace(PAPER, graph=bad_triangle)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        (dict(mass=-1.0), "mass must be a positive"),
        (dict(mass=0.0), "mass must be a positive"),
        (dict(inertia=((0.1, 0, 0), (0, -0.2, 0), (0, 0, 0.3))), "positive definite"),
        (dict(inertia=((0.1, 0.05, 0), (0, 0.2, 0), (0, 0, 0.3))), "symmetric"),
        (dict(f_max=50.0), r"not above the hover thrust m g = 80\.360"),
        (dict(tau_max=(1.0, 0.0, 1.0)), "tau_max must be three positive"),
    ],
)
def test_vehicle_errors_name_the_field_and_fix(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        VehicleParams(**kwargs)


@pytest.mark.parametrize(
    ("factory", "pattern"),
    [
        (lambda: SensorNoise(pos=-0.1), "SensorNoise.pos"),
        (lambda: Constraints(terminate_on=("crash",)), "unknown names"),
        (lambda: Constraints(collision_distance=30.0), "collision_distance < sensing_range"),
        (lambda: Funnel(L0=0.1, L_inf=0.5), "L_inf <= L0"),
        (lambda: Target(kind="spiral"), "Target.kind"),
        (lambda: InitialState(positions=((0, 0), (1, 1))), r"\(N, 3\)"),
        (lambda: qf.parallel_env("paper", action_mode="teleport"), "action_mode"),
        (lambda: qf.parallel_env("paper", agent_dt=0.003), "whole multiple"),
        (lambda: qf.parallel_env("paper", max_steps=0), "max_steps"),
        (lambda: qf.parallel_env("paper", render_mode="ascii"), "render_mode"),
        (lambda: qf.vector_env(0), "num_swarms"),
        (lambda: qf.ExpertGains(K_xi=2.0), r"K_xi > \(k1 \+ 1\)/2"),
    ],
)
def test_other_configuration_errors(factory, pattern):
    with pytest.raises((ValueError, TypeError), match=pattern):
        factory()


# ----------------------------------------------------------------------------- faults
def test_expert_near_its_domain_edges_stays_finite_and_flags():
    """A vehicle tilted to 89.9 degrees and an edge 0.1 mm inside the funnel wall: finite,
    saturated commands (the kernel-level clamp flag is tested in tests/control/test_expert.py)."""
    from quadformation_env.control.expert import FLAG_THRUST_SAT, FLAG_TILT_SAT, FLAG_TORQUE_SAT

    pos = ((0.0, 0.0, 0.0), (0.3001, 0.0, 0.0), (0.15, 0.9, 0.0))
    sc = dataclasses.replace(
        PAPER, initial=InitialState(positions=pos, euler=((0.0, np.radians(89.9), 0.0), (0, 0, 0), (0, 0, 0))),
        sensor_noise=SensorNoise.off(), disturbance=NO_DISTURBANCE, constraints=Constraints(terminate_on=()),
    )
    env = qf.parallel_env(sc)
    obs, _ = env.reset(seed=0)
    pol = qf.ExpertPolicy(env)
    flags = 0
    for _ in range(50):
        act = pol(obs)
        assert all(np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1) for a in act.values())
        flags |= int(np.bitwise_or.reduce(pol.flags.ravel()))
        obs, rew, term, trunc, infos = env.step(act)
        assert all(np.all(np.isfinite(o)) for o in obs.values())
        if not env.agents:
            break
    assert flags & (FLAG_THRUST_SAT | FLAG_TILT_SAT | FLAG_TORQUE_SAT)  # it saturates and says so


def test_huge_disturbance_ends_with_a_reason_never_nan():
    from quadformation_env.dynamics import FunctionDisturbance

    dist = FunctionDisturbance(fn=lambda t: np.full(np.shape(t) + (1, 6), 1e7), max_abs=(1e7,) * 6)
    env = qf.parallel_env("paper", disturbance=dist, constraints=Constraints(terminate_on=()))
    obs, _ = env.reset(seed=0)
    pol = qf.ExpertPolicy(env)
    for _ in range(100):
        obs, rew, term, trunc, infos = env.step(pol(obs))
        for a in obs:
            assert np.all(np.isfinite(obs[a])) and np.isfinite(rew[a])
            assert all(np.isfinite(v) for k, v in infos[a].items() if isinstance(v, float))
        if not env.agents:
            break
    assert infos["quad_0"]["termination_reason"] in ("diverged", "non_finite")
    assert np.all(np.isfinite(env.state()))


# ----------------------------------------------------------------------------- fuzzing
scenario_strategy = st.fixed_dictionaries(
    {
        "name": st.sampled_from(["paper", "tetrahedron", "octahedron"]),
        "noise": st.floats(0.0, 0.05),
        "jitter": st.floats(0.0, 2.0),
        "tilt": st.floats(0.0, 70.0),
        "phase": st.floats(0.0, 3.0),
        "agent_mult": st.integers(1, 5),
        "mode": st.sampled_from(["wrench", "residual"]),
        "wind": st.booleans(),
    }
)
action_strategy = st.lists(
    st.lists(st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False), min_size=4, max_size=4),
    min_size=1, max_size=6,
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cfg=scenario_strategy, actions=action_strategy, seed=st.integers(0, 2**31 - 1))
def test_fuzz_api_invariants(cfg, actions, seed):
    base = qf.make_scenario(cfg["name"])
    ini = dataclasses.replace(base.initial, position_jitter=cfg["jitter"], random_tilt_deg=cfg["tilt"])
    kw = dict(initial=ini, disturbance_phase_range=cfg["phase"], max_steps=12,
              sensor_noise=SensorNoise(cfg["noise"], cfg["noise"], cfg["noise"] / 5, cfg["noise"], cfg["noise"]))
    if not cfg["wind"]:
        kw["disturbance"] = None
    env = qf.parallel_env(cfg["name"], action_mode=cfg["mode"], agent_dt=0.002 * cfg["agent_mult"], **kw)
    obs, infos = env.reset(seed=seed)
    assert set(obs) == set(env.possible_agents) == set(env.agents)
    steps = 0
    while env.agents:
        a = np.asarray(actions[steps % len(actions)], dtype=np.float32)
        obs, rew, term, trunc, infos = env.step({ag: a for ag in env.agents})
        steps += 1
        for ag in obs:
            assert env.observation_space(ag).shape == obs[ag].shape
            assert np.all(np.isfinite(obs[ag])) and np.isfinite(rew[ag])
            inf = infos[ag]
            assert inf["cost"] >= 0 and all(inf[f"cost_{k}"] in (0.0, 1.0) for k in
                                            ("collision", "connectivity", "funnel", "overturn"))
            assert inf["termination_reason"] in TERMINATION_REASONS
            assert term[ag] == (inf["termination_reason"] != "")
            assert not (term[ag] and trunc[ag])
        assert np.all(np.isfinite(env.state())) and env.state().shape == env.state_space.shape
    assert steps <= 12


# ----------------------------------------------------------------------------- determinism, processes
ROLLOUT = """
import numpy as np, quadformation_env as qf
env = qf.parallel_env("paper")
obs, _ = env.reset(seed=11)
pol = qf.ExpertPolicy(env)
for _ in range(200):
    obs, *_ = env.step(pol(obs))
print(env.state().tobytes().hex())
"""


def test_same_seed_same_rollout_in_fresh_interpreters():
    out = [subprocess.run([sys.executable, "-c", ROLLOUT], capture_output=True, text=True, check=True).stdout
           for _ in range(2)]
    assert out[0] == out[1] and len(out[0]) > 100


SIGNALS = """
import hashlib, numpy as np, quadformation_env as qf
from quadformation_env.envs import FormationSim
h = hashlib.sha1()
for name in ("tetrahedron", "gusty_wind"):  # the ideal-actuator kernel and the actuator/wind one
    core = FormationSim(qf.make_scenario(name), 2, action_mode="wrench")
    core.reset([np.random.default_rng(5 + k) for k in range(2)])
    hover, rng = core.hover_action(), np.random.default_rng(3)
    for _ in range(40):
        r = core.step(hover + 0.05 * rng.standard_normal(hover.shape))
        h.update(np.ascontiguousarray(r.signals).tobytes())
print(h.hexdigest())
"""


@pytest.mark.slow
def test_compiling_process_and_cache_loading_process_agree(tmp_path):
    """Bitwise the same constraint signals from the process that compiles the kernels (an
    empty numba cache) and from one that loads them from that cache. Until ``_tilt_cosine``
    set ``fastmath=False`` it inherited the ``contract`` of whichever kernel compiled it
    first, and this gave ``margin_overturn`` 1 ulp apart between the two processes."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba_cache"))
    out = [subprocess.run([sys.executable, "-c", SIGNALS], capture_output=True, text=True, check=True,
                          env=env).stdout for _ in range(2)]
    assert out[0] == out[1] and len(out[0].strip()) == 40


def _package_kernels():
    """Every numba dispatcher defined in the package (modules that import, SB3's optional)."""
    kernels = {}
    for info in pkgutil.walk_packages(qf.__path__, "quadformation_env."):
        try:
            mod = importlib.import_module(info.name)
        except ImportError:
            continue
        for obj in vars(mod).values():
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__.startswith("quadformation_env"):
                kernels[id(obj)] = obj  # (closures from one factory share a qualified name)
    return kernels


def _callees(kernel):
    """The dispatchers a kernel's source names, directly, as ``module.name`` (static) or as a
    variable of the factory that made it (a closure)."""

    def names(code):
        out = set(code.co_names)
        for const in code.co_consts:
            if isinstance(const, types.CodeType):
                out |= names(const)
        return out

    code, cells = kernel.py_func.__code__, kernel.py_func.__closure__ or ()
    glb = {**kernel.py_func.__globals__, **{v: c.cell_contents for v, c in zip(code.co_freevars, cells, strict=True)}}
    used = names(code) | set(code.co_freevars)
    found = []
    for name in used:
        obj = glb.get(name)
        if isinstance(obj, CPUDispatcher):
            found.append(obj)
        elif isinstance(obj, types.ModuleType):
            found += [getattr(obj, a) for a in used if isinstance(getattr(obj, a, None), CPUDispatcher)]
    return found


def test_no_kernel_inherits_fastmath_from_its_caller():
    """A jitted function that leaves ``fastmath`` unset is compiled with the flags of the
    caller being compiled (numba's ``Flags.inherit_if_not_set``), so a function called from a
    ``fastmath`` kernel and from elsewhere compiles to whichever variant the process needed
    first: results that depend on the compile order (the 1-ulp ``margin_overturn`` that
    ``_tilt_cosine`` gave before it set ``fastmath=False``). Every function a ``fastmath``
    kernel reaches must therefore set ``fastmath`` itself, ``False`` included, unless it is
    ``inline="always"`` (its code becomes the caller's, with the caller's flags; what it calls
    is then checked as the caller's). The compile-order slow test above checks two scenarios'
    outputs; this checks the call graph."""
    kernels = _package_kernels()
    assert len(kernels) > 50  # the walk found the package's kernels
    unset = {}
    for root in kernels.values():
        if not root.targetoptions.get("fastmath"):
            continue
        stack, seen = [root], set()
        while stack:
            k = stack.pop()
            if id(k) in seen:
                continue
            seen.add(id(k))
            for c in _callees(k):
                explicit = "fastmath" in c.targetoptions
                inlined = c.targetoptions.get("inline") == "always"
                if not explicit and not inlined:
                    unset.setdefault(c.py_func.__qualname__, set()).add(root.py_func.__qualname__)
                if inlined or not explicit:  # compiled with the root's flags: what it calls is too
                    stack.append(c)
    assert not unset, f"set fastmath explicitly on these (callee: fastmath kernels reaching it): {unset}"


def test_envs_and_factories_pickle():
    for make in (lambda: qf.parallel_env("paper"), lambda: qf.vector_env(2, "paper"),
                 lambda: qf.parallel_env("paper", action_mode="residual")):
        env = make()
        env.reset(seed=0)
        clone = pickle.loads(pickle.dumps(env))
        np.testing.assert_array_equal(clone.state(), env.state())
    pickle.loads(pickle.dumps(qf.parallel_env))


def test_sb3_subproc_vec_env_runs_the_single_view():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from quadformation_env.wrappers.sb3 import SingleAgentView

    venv = SubprocVecEnv([lambda: SingleAgentView("paper", action_mode="residual") for _ in range(2)],
                         start_method="spawn")
    try:
        venv.seed(0)
        obs = venv.reset()
        for _ in range(5):
            obs, rew, done, info = venv.step(np.zeros((2, 4), np.float32))
        assert obs.shape[0] == 2 and np.all(np.isfinite(obs))
    finally:
        venv.close()


def test_close_is_idempotent_and_reset_reopens():
    for env in (qf.parallel_env("paper", render_mode="rgb_array"), qf.vector_env(2, "paper"), qf.env("paper")):
        env.reset(seed=0)
        env.close()
        env.close()
        env.reset(seed=0)


@pytest.mark.slow
@pytest.mark.parametrize("view", ["parallel", "vector"])
def test_soak_short(view):
    """A shorter version of ``benchmarks/soak.py``: 60k env steps with autoreset.

    Drift: the soaked env steps no slower than twice a fresh one, the two stepped in
    alternating blocks. (The first against the last tenth of the run also compared the
    host's speed at two moments, and failed in CI on a host whose speed doubled or halved for
    seconds at a time.) A slowdown of the whole process, shared by both envs, is not caught
    by this; growing memory is, by the tracemalloc check."""
    from quadformation_env.harness.reliability import soak

    r = soak(view, 60_000, num_envs=16)
    assert r.nonfinite == 0
    assert r.episodes > 100 and r.terminations > 0
    assert r.memory_end_kib - r.memory_start_kib < 2048  # no growth beyond 2 MiB over the run
    assert r.step_time_soaked_us < 2.0 * r.step_time_fresh_us  # no drift


# ----------------------------------------------------------------------------- inputs at the public API
def _stacked_obs(env, obs):
    return np.array([obs[a] for a in env.possible_agents])[None]


@pytest.mark.parametrize("width", [37, 19, 39])
def test_expert_refuses_observations_of_another_width(width):
    """The expert kernel copies the expert's 38 columns of every row: a narrower array was
    read out of bounds (wrong actions, or SIGSEGV past a guard page), so it is refused, and a
    refused call changes nothing."""
    env = qf.parallel_env("paper")
    obs, _ = env.reset(seed=0)
    pol = qf.ExpertPolicy(env)
    obs, *_ = env.step(pol(obs))  # past t = 0
    stack = _stacked_obs(env, obs)
    state = pol.expert.state.copy()
    bad = np.zeros((1, 3, width), np.float32)
    bad[..., : min(width, 38)] = stack[..., : min(width, 38)]
    with pytest.raises(ValueError, match=r"observations must have shape \(1, 3, 38\)"):
        pol.act(bad)
    for other in (stack[0], stack.astype(np.float16), stack.tolist(), np.zeros((2, 3, 38), np.float32)):
        with pytest.raises(ValueError, match="observations"):
            pol.act(other)
    np.testing.assert_array_equal(pol.expert.state, state)
    # a non-contiguous view is copied, not misread: the command of the contiguous array
    twin = pickle.loads(pickle.dumps(pol))
    wide = np.zeros((1, 3, 76), np.float32)
    wide[..., ::2] = stack
    np.testing.assert_array_equal(twin.act(wide[..., ::2]), pol.act(stack.copy()))


def test_expert_sample_kernel_checks_the_observation_width():
    from quadformation_env.control.hosted import expert_sample

    env = qf.parallel_env("paper")
    obs, _ = env.reset(seed=0)
    pol = qf.ExpertPolicy(env)
    args = pol.expert.sample_args(_stacked_obs(env, obs))
    with pytest.raises(ValueError, match="expert_sample"):
        expert_sample(np.ascontiguousarray(args[0][..., :37]), *args[1:])


@pytest.mark.parametrize(
    ("factory", "field"),
    [
        (lambda: InitialState(PAPER.initial.positions, euler=((np.nan, 0, 0),) * 3, overturn_clip_deg=None),
         "InitialState.euler"),
        (lambda: InitialState(PAPER.initial.positions, euler=((np.nan, 0, 0),) * 3), "InitialState.euler"),
        (lambda: Funnel(U0=np.inf), "Funnel.U0"),
        (lambda: qf.scenarios.RewardWeights(control=np.nan), "RewardWeights.control"),
        (lambda: qf.scenarios.RewardWeights(formation=np.inf), "RewardWeights.formation"),
        (lambda: SensorNoise(pos=1e300), "SensorNoise.pos"),
        (lambda: InitialState(((1e308, 0, 0), (1e308, 1, 0), (1e308, 0, 1))), "InitialState.positions"),
        (lambda: qf.make_scenario("paper", disturbance_phase_range=np.inf), "disturbance_phase_range"),
        (lambda: InitialState(PAPER.initial.positions, position_jitter=np.nan), "InitialState.position_jitter"),
        (lambda: qf.parallel_env("paper", max_steps=True), "max_steps"),
    ],
)
def test_configurations_that_leaked_non_finite_values_are_refused(factory, field):
    with pytest.raises(ValueError, match=field):
        factory()


@pytest.mark.parametrize(
    ("overrides", "reason"),
    [
        (dict(disturbance=qf.dynamics.Push(start=0.0, duration=1.0, force=(1e300, 0.0, 0.0))), "diverged"),
        (dict(disturbance=qf.dynamics.Push(start=0.0, duration=1.0, force=(1e300, 0.0, 0.0)),
              vehicles=(VehicleParams(mass=1e-300),) * 3), "non_finite"),
        (dict(vehicles=(VehicleParams(mass=1e-300, inertia=((1e-300, 0, 0), (0, 1e-300, 0), (0, 0, 1e-300))),) * 3),
         "non_finite"),
    ],
)
def test_numerical_failures_report_finite_infos(overrides, reason):
    """A state that turns non-finite in the first physics step of an agent step left the
    overturn margin at its start value, inf."""
    env = qf.parallel_env("paper", sensor_noise=None, **overrides)
    obs, _ = env.reset(seed=0)
    before = env.state()
    obs, rew, term, trunc, infos = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    assert infos["quad_0"]["termination_reason"] == reason and all(term.values())
    for a in obs:
        assert np.all(np.isfinite(obs[a])) and np.isfinite(rew[a])
        floats = {k: v for k, v in infos[a].items() if isinstance(v, float)}
        assert all(np.isfinite(v) for v in floats.values()), floats
    n = env.core.n
    np.testing.assert_array_equal(env.state()[: 18 * n], before[: 18 * n])  # restored (the clock moved on)


def _aec_rollout(bad_turn=None, steps=6):
    env = qf.env("paper")
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    refused = 0
    for k in range(steps):
        agent = env.agent_selection
        if k == bad_turn:
            for bad in (np.array([np.nan, 0, 0, 0], np.float32), np.zeros(3, np.float32), "x"):
                with pytest.raises(ValueError, match=agent):
                    env.step(bad)
                refused += 1
                assert env.agent_selection == agent  # still its turn
        env.step(rng.uniform(-1, 1, 4).astype(np.float32))
    return env.unwrapped.state(), refused


def test_aec_env_refuses_a_bad_action_at_its_turn_and_stays_as_it_was():
    clean, _ = _aec_rollout()
    for turn in (0, 1, 2, 4):
        state, refused = _aec_rollout(bad_turn=turn)
        assert refused == 3
        np.testing.assert_array_equal(state, clean)


def test_single_agent_view_takes_samples_of_its_own_action_space():
    from gymnasium.utils.env_checker import check_env

    pytest.importorskip("stable_baselines3")
    from quadformation_env.wrappers.sb3 import SingleAgentView

    for mode in ("residual_velocity", "residual", "wrench"):
        view = SingleAgentView("paper", action_mode=mode)
        view.action_space.seed(0)
        view.reset(seed=0)
        for _ in range(3):
            obs, rew, term, trunc, info = view.step(view.action_space.sample())
            assert np.all(np.isfinite(obs)) and np.isfinite(rew)
        with pytest.raises(ValueError, match="quad_0"):
            view.step(np.zeros(view.action_space.shape[0] + 1, np.float32))
    check_env(SingleAgentView("paper", action_mode="residual_velocity"), skip_render_check=True)


@pytest.mark.parametrize("mode", ["residual", "residual_velocity"])
def test_residual_modes_refuse_an_infeasible_funnel_at_construction(mode):
    with pytest.raises(ValueError, match=r"edge quad_\d-quad_\d: distance .* outside the funnel .* by"):
        qf.parallel_env("paper", action_mode=mode, funnel=Funnel(U0=1.0))
    with pytest.raises(ValueError, match="outside the funnel"):
        qf.vector_env(2, "paper", action_mode=mode, funnel=Funnel(U0=1.0))


@pytest.mark.parametrize("mask", [[True], [True, False, True], [1, 0], np.array([[True, False]]), "ab"])
def test_a_bad_reset_mask_is_refused_and_changes_nothing(mask):
    venv = qf.vector_env(2, "paper")
    venv.reset(seed=0)
    for _ in range(3):
        venv.step(np.zeros((2, 3, 4), np.float32))
    state, t, obs = venv.state().copy(), venv.core.t.copy(), venv.core.obs.copy()
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": mask})
    with pytest.raises(ValueError, match="reset mask"):
        venv.core.reset(venv.swarm_rngs, np.asarray(mask))
    np.testing.assert_array_equal(venv.state(), state)
    np.testing.assert_array_equal(venv.core.t, t)
    np.testing.assert_array_equal(venv.core.obs, obs)


@pytest.mark.parametrize(
    ("action", "pattern"),
    [
        ([10**400, 0, 0, 0], "quad_0 cannot be cast"),
        (np.array([0.1 + 1j, 0, 0, 0]), "quad_0 cannot be cast"),
        (np.array(["0.1", "0", "0", "0"]), "quad_0 cannot be cast"),
        ([[0.1, 0.0], [0.0, 0.0]], "quad_0"),
    ],
)
def test_bad_action_values_raise_value_error_naming_the_agent(action, pattern):
    env = qf.parallel_env("paper")
    env.reset(seed=0)
    before = env.state()
    good = {a: np.zeros(4, np.float32) for a in env.agents}
    with pytest.raises(ValueError, match=pattern):
        env.step({**good, "quad_0": action})
    np.testing.assert_array_equal(env.state(), before)
    with pytest.raises(ValueError, match="actions"):
        env.core.step(np.array([[action if i == 0 else [0, 0, 0, 0] for i in range(3)]], dtype=object))
    with pytest.raises(ValueError, match="actions"):
        qf.vector_env(1).step(np.full((1, 3, 4), 0.1 + 1j))


@pytest.mark.parametrize(
    ("factory", "field"),
    [
        (lambda: qf.parallel_env("paper", agent_dt=np.inf), "agent_dt"),
        (lambda: qf.parallel_env("paper", agent_dt=1e300), "agent_dt"),
        (lambda: qf.parallel_env("paper", agent_dt=1e4), "agent_dt"),  # 5e6 control samples a step
        (lambda: qf.parallel_env("paper", duration=np.inf), "duration"),
        (lambda: qf.parallel_env("paper", action_mode="residual", residual_scale="0.1"), "residual_scale"),
        (lambda: qf.vector_env(True), "num_swarms"),
        (lambda: qf.parallel_env("paper", sim_dt=1e-300), "sim_dt"),
        (lambda: qf.parallel_env("paper", leader=True), "leader"),
        (lambda: qf.parallel_env("paper", funnel=5.0), "Scenario.funnel"),
    ],
)
def test_wrong_keywords_raise_value_error_naming_the_field(factory, field):
    with pytest.raises((ValueError, TypeError), match=field) as info:
        factory()
    assert not isinstance(info.value, OverflowError)
    assert isinstance(info.value, ValueError) or field == "Scenario.funnel"


def _fake_checkpoint(root, files):
    import json

    ckpt = root / "checkpoints" / "step_5"
    ckpt.mkdir(parents=True)
    for name in ("policy.pt", "normalizer.npz", "config.json", "state.json"):
        (ckpt / name).write_bytes(b"x" * 10)
    (ckpt / "manifest.json").write_text(json.dumps({"format": "quadformation_env-model-2", "num_timesteps": 5,
                                                    "files": files}))
    return str(ckpt)


def test_malformed_manifest_and_config_files_raise_checkpoint_errors(tmp_path):
    pytest.importorskip("stable_baselines3")
    from quadformation_env.harness.runs import CheckpointError, verify_checkpoint
    from quadformation_env.harness.training import TrainConfig, saved_config, train

    names = ("policy.pt", "normalizer.npz", "config.json")
    for k, files in enumerate(([], {n: {"size": 10} for n in names}, dict.fromkeys(names, "x"),
                               {n: {"size": 10, "sha256": "0"} for n in names[:2]})):
        with pytest.raises(CheckpointError, match="corrupt"):
            verify_checkpoint(_fake_checkpoint(tmp_path / str(k), files))
    out = tmp_path / "run"
    out.mkdir()
    for garbled in ('{"seed": 0', "[1, 2]", "\x00\xff"):
        (out / "config.json").write_text(garbled, encoding="latin-1")
        with pytest.raises(CheckpointError, match="config.json.*corrupt"):
            saved_config(str(out))
        with pytest.raises(CheckpointError, match="config.json.*corrupt"):
            train(TrainConfig(out_dir=str(out)), resume=True)


def test_huge_batches_are_refused_before_allocating():
    """``vector_env(10**9)`` is refused with the estimate, in a child process whose address
    space is capped so that a regression would fail fast instead of filling the machine."""
    code = (
        "import resource, time\n"
        "resource.setrlimit(resource.RLIMIT_AS, (16 << 30, 16 << 30))\n"
        "import quadformation_env as qf\n"
        "t = time.perf_counter()\n"
        "try:\n"
        "    qf.vector_env(num_envs=10**9)\n"
        "except MemoryError as exc:\n"
        "    print(f'{time.perf_counter() - t:.3f}', exc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    seconds, _, message = out.stdout.strip().partition(" ")
    assert "1000000000 swarms of this configuration need about" in message and "KiB each" in message, message
    assert float(seconds) < 1.0


@pytest.mark.parametrize(
    ("scenario", "kw"),
    [("paper", {}), ("paper", {"action_mode": "residual"}), ("gusty_wind", {}), ("degraded_sensing", {}),
     ("swarm9", {"action_mode": "residual_velocity"}), ("push", {"agent_dt": 0.02})],
)
def test_memory_estimate_matches_what_a_batch_takes(scenario, kw):
    """The estimate per swarm against the growth of the traced memory (numpy's allocations
    included) from 8 to 136 swarms, over construction, reset and a few steps."""
    import gc
    import tracemalloc

    from quadformation_env.envs import FormationSim

    def traced(b):
        gc.collect()
        tracemalloc.start()
        venv = qf.vector_env(b, scenario, **kw)
        venv.reset(seed=0)
        for _ in range(3):
            venv.step(np.zeros(venv.action_space.shape, np.float32))
        cur, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return venv, cur, peak

    traced(8)  # first calls: lazily loaded kernels and caches
    _, cur0, peak0 = traced(8)
    venv, cur1, peak1 = traced(136)
    core = venv.core
    estimate = FormationSim.memory_per_swarm(core.scenario, core.action_mode, core.samples_per_step)
    held, peak = (cur1 - cur0) / 128, (peak1 - peak0) / 128
    assert 0.8 * held <= estimate <= 2.0 * peak, (estimate, held, peak)


def test_check_memory_refuses_what_does_not_fit(monkeypatch):
    from quadformation_env import _memory

    monkeypatch.setattr(_memory, "available_memory", lambda: 1 << 30)
    _memory.check_memory(1 << 29, "half")
    with pytest.raises(MemoryError, match=r"2 swarms need about 2 GiB \(1048576.0 KiB each\).* about 1 fit"):
        _memory.check_memory(2 << 30, "2 swarms", 1 << 30)
    assert _memory.available_memory.__module__  # the patched one
    monkeypatch.undo()
    assert _memory.available_memory() > 0


def test_remove_temporaries_deletes_what_a_killed_run_left(tmp_path):
    pytest.importorskip("stable_baselines3")
    from quadformation_env.harness.runs import remove_temporaries

    out = tmp_path / "run"
    (out / "checkpoints" / "step_5").mkdir(parents=True)
    (out / "checkpoints" / ".tmp_step_10_abc").mkdir()
    (out / "checkpoints" / ".tmp_step_10_abc" / "policy.pt").write_bytes(b"x")
    (out / ".tmp_best_xyz").mkdir()
    (out / ".old_q").mkdir()
    (out / ".tmp_k.json").write_text("{")
    (out / "config.json").write_text("{}")
    removed = remove_temporaries(str(out))
    assert len(removed) == 4
    assert sorted(os.listdir(out)) == ["checkpoints", "config.json"]
    assert os.listdir(out / "checkpoints") == ["step_5"]


def test_numpy_integer_seeds_are_accepted_everywhere_and_bools_refused():
    env = qf.parallel_env("paper")
    a, _ = env.reset(seed=np.int64(3))
    b, _ = qf.parallel_env("paper").reset(seed=3)
    np.testing.assert_array_equal(a["quad_0"], b["quad_0"])
    venv = qf.vector_env(2, "paper")
    obs, _ = venv.reset(seed=np.int64(3))
    np.testing.assert_array_equal(obs[0, 0], a["quad_0"])
    obs2, _ = venv.reset(seed=[np.int32(3), np.uint8(4)])
    np.testing.assert_array_equal(obs2, obs)
    for bad in (True, -1, 1.5, "3"):
        with pytest.raises(ValueError, match="seed"):
            env.reset(seed=bad)
        with pytest.raises(ValueError, match="seed"):
            venv.reset(seed=bad)


def test_bounds_checked_kernels_compile_into_a_cache_of_their_own(tmp_path):
    """What CI's ``NUMBA_BOUNDSCHECK=1`` job relies on: with a ``NUMBA_CACHE_DIR`` of its own, a
    kernel indexed out of bounds raises ``IndexError`` (here ``clip_actions`` writing past a
    short output), its bounds-checked build lands in that folder, and the package's own cache
    is neither read nor written."""
    package = os.path.dirname(qf.__file__)

    def cached():
        out = {}
        for root, _, files in os.walk(package):
            for name in files:
                if name.endswith((".nbi", ".nbc")):
                    path = os.path.join(root, name)
                    out[path] = os.stat(path).st_mtime_ns
        return out

    code = ("import numpy as np\n"
            "from quadformation_env.envs.fused import clip_actions\n"
            "try:\n"
            "    clip_actions(np.zeros((2, 3, 4)), np.zeros((1, 3, 4)))\n"
            "except IndexError as exc:\n"
            "    print('IndexError', exc)\n")
    before = cached()
    env = dict(os.environ, NUMBA_BOUNDSCHECK="1", NUMBA_CACHE_DIR=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert out.stdout.startswith("IndexError"), out.stdout + out.stderr[-2000:]
    assert any(name.endswith(".nbi") for _, _, files in os.walk(tmp_path) for name in files)
    assert cached() == before
