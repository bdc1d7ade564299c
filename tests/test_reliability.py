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
    saturated commands (the kernel-level clamp flag is tested in test_expert_unit.py)."""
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
                kernels[(obj.py_func.__module__, obj.py_func.__qualname__)] = obj
    return kernels


def _callees(kernel):
    """The dispatchers a kernel's source names, directly or as ``module.name`` (static)."""

    def names(code):
        out = set(code.co_names)
        for const in code.co_consts:
            if isinstance(const, types.CodeType):
                out |= names(const)
        return out

    glb, used = kernel.py_func.__globals__, names(kernel.py_func.__code__)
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
    from quadformation_env.reliability import soak

    r = soak(view, 60_000, num_envs=16)
    assert r.nonfinite == 0
    assert r.episodes > 100 and r.terminations > 0
    assert r.memory_end_kib - r.memory_start_kib < 2048  # no growth beyond 2 MiB over the run
    assert r.step_time_soaked_us < 2.0 * r.step_time_fresh_us  # no drift
