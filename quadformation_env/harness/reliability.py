"""Soak runs: many env steps with autoreset, checking finiteness, memory and step time.

``python benchmarks/soak.py --steps 1000000`` runs the full soak; a slow test runs a short one.
"""

from __future__ import annotations

import time
import tracemalloc
from dataclasses import asdict, dataclass

import numpy as np

from ..envs import parallel_env, vector_env


@dataclass
class SoakResult:
    """What a soak run measured.

    Attributes:
        view: ``"parallel"`` or ``"vector"``.
        env_steps: Agent steps of whole swarms taken (a vector step of B swarms counts B).
        episodes: Episodes ended (terminated or truncated).
        terminations: Episodes ended by a constraint or numerical failure.
        nonfinite: Observations, rewards or states with a NaN or inf (must be 0).
        memory_start_kib, memory_end_kib, memory_peak_kib: ``tracemalloc`` traced memory after
            the warm-up window, at the end, and the peak, KiB.
        step_time_first_us, step_time_last_us: Median wall time per env step over the first and
            the last tenth of the run (after warm-up), microseconds. Reported, not a drift
            test: a host whose speed changes during the run moves them apart.
        step_time_soaked_us, step_time_fresh_us: Median wall time per env step, after the run,
            of the soaked env and of a fresh one built and reset the same way, stepped in
            alternating blocks (so a change of the host's speed reaches both; ``tracemalloc``
            off, so far below the figures above), microseconds. A soaked env that got slower
            (drift) shows as the first above the second.
        wall_s: Total wall time, s.
    """

    view: str
    env_steps: int
    episodes: int
    terminations: int
    nonfinite: int
    memory_start_kib: float
    memory_end_kib: float
    memory_peak_kib: float
    step_time_first_us: float
    step_time_last_us: float
    step_time_soaked_us: float
    step_time_fresh_us: float
    wall_s: float

    def as_dict(self) -> dict:
        return asdict(self)


def _make(view: str, scenario: str, num_envs: int, max_steps: int, seed: int):
    """The env of a soak run, reset with ``seed``, and the env steps one call takes."""
    if view == "parallel":
        env = parallel_env(scenario, max_steps=max_steps)
        per_call = 1
    elif view == "vector":
        env = vector_env(num_envs, scenario, max_steps=max_steps)
        per_call = num_envs
    else:
        raise ValueError(f"view must be 'parallel' or 'vector', got {view!r}")
    env.reset(seed=seed)
    return env, per_call


def _step(env, view: str, rng: np.random.Generator, action_scale: float) -> tuple[int, int, bool]:
    """One call of ``env.step`` with random actions (autoreset): ``(episodes ended, of them
    terminated, a non-finite observation or reward)``."""
    if view == "parallel":
        if not env.agents:
            env.reset()
        act = {a: rng.uniform(-action_scale, action_scale, 4).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, _ = env.step(act)
        done = any(term.values()) or any(trunc.values())
        bad = not (all(np.isfinite(o).all() for o in obs.values()) and np.isfinite(list(rew.values())).all())
        return int(done), int(any(term.values())), bad
    act = rng.uniform(-action_scale, action_scale, env.action_space.shape).astype(np.float32)
    obs, rew, term, trunc, _ = env.step(act)
    bad = not (np.isfinite(obs).all() and np.isfinite(rew).all())
    return int(np.sum(term | trunc)), int(np.sum(term)), bad


def _alternating_step_times(envs, view: str, rng: np.random.Generator, action_scale: float,
                            rounds: int = 20, block: int = 25) -> list[float]:
    """Median wall time per ``step`` call of each env in ``envs``, s, stepped ``block`` calls at
    a time in turn for ``rounds`` rounds (after one untimed block each)."""
    times = [[] for _ in envs]
    for r in range(rounds + 1):
        for env, out in zip(envs, times, strict=True):
            for _ in range(block):
                t0 = time.perf_counter()
                _step(env, view, rng, action_scale)
                if r:
                    out.append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in times]


def soak(view: str = "parallel", env_steps: int = 1_000_000, *, num_envs: int = 16, seed: int = 0,
         scenario: str = "paper", max_steps: int = 200, action_scale: float = 0.3) -> SoakResult:
    """Step ``view`` for ``env_steps`` with random actions and autoreset.

    Random actions in ``[-action_scale, action_scale]`` overturn and collide vehicles often,
    so resets, terminations and the divergence guard are exercised as well as plain steps;
    ``max_steps`` truncates the others. After the run, the soaked env and a fresh one are
    stepped in alternating blocks to compare their step times.
    """
    rng = np.random.default_rng(seed)
    env, per_call = _make(view, scenario, num_envs, max_steps, seed)
    calls = max(1, env_steps // per_call)
    warm = max(1, calls // 20)
    episodes = terminations = nonfinite = 0
    times = np.zeros(calls)
    t_all = time.perf_counter()
    mem_start = 0.0
    tracemalloc.start()
    try:
        for k in range(calls):
            if k == warm:
                mem_start = tracemalloc.get_traced_memory()[0] / 1024
                tracemalloc.reset_peak()
            t0 = time.perf_counter()
            ended, term, bad = _step(env, view, rng, action_scale)
            times[k] = time.perf_counter() - t0
            episodes += ended
            terminations += term
            nonfinite += int(bad or not np.isfinite(env.state()).all())
        mem_end, mem_peak = (m / 1024 for m in tracemalloc.get_traced_memory())
    finally:
        tracemalloc.stop()
    body = times[warm:]
    first, last = body[: max(1, len(body) // 10)], body[-max(1, len(body) // 10):]
    fresh, _ = _make(view, scenario, num_envs, max_steps, seed + 1)
    soaked_t, fresh_t = _alternating_step_times((env, fresh), view, rng, action_scale)
    return SoakResult(view, calls * per_call, episodes, terminations, nonfinite, mem_start, mem_end, mem_peak,
                      float(np.median(first) * 1e6), float(np.median(last) * 1e6), soaked_t * 1e6, fresh_t * 1e6,
                      time.perf_counter() - t_all)
