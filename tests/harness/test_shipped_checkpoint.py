"""The shipped checkpoints: the residual (agents/checkpoints/residual_velocity_randomized_mismatch)
and the from-scratch learners (agents/checkpoints/<algo>_paper).

The residual must load with the package alone (no training run), fly the nominal paper scenario and
the mismatched plant for the full 60 s without any constraint violation, with the safety
layer on (its default), with steady-state errors within the do-no-harm bounds against the
expert on the same seeds; and ``agents/evaluate.py`` must pick it up when ``--model`` is
not given. Each learner must load, be what its config says and fly ``paper`` for 60 s without a
collision or overturn (they do not fly the task yet: no bound on their errors).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from _scripts import load_script  # noqa: E402

from quadformation_env.harness import rl_eval  # noqa: E402
from quadformation_env.harness.policies import PolicySpec, sb3_spec  # noqa: E402
from quadformation_env.harness.runs import read_run_config  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SHIPPED = os.path.join(ROOT, "agents", "checkpoints", "residual_velocity_randomized_mismatch")
SEEDS = (100_000, 100_001, 100_002)


def test_shipped_checkpoint_files_are_small():
    for name in ("policy.pt", "normalizer.npz", "config.json", "manifest.json"):
        path = os.path.join(SHIPPED, name)
        assert os.path.isfile(path), path
    total = sum(os.path.getsize(os.path.join(SHIPPED, f)) for f in os.listdir(SHIPPED))
    assert total < 1_000_000, f"the shipped checkpoint is {total} bytes"
    cfg = read_run_config(SHIPPED)
    assert cfg["action_mode"] == "residual_velocity"
    assert cfg["scenario"] == "randomized_mismatch"
    assert cfg["observe_time"] is False  # the policy cannot key on the clock
    assert cfg["reward"] == ["formation_scale=0.002"]  # the recipe's training reward
    assert cfg["timesteps"] == 4_000_000 and cfg["duration"] is None  # the full 60 s horizon


def test_shipped_checkpoint_flies_paper_without_violation():
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    res = rl_eval.evaluate({"residual": sb3_spec(SHIPPED)}, "paper", SEEDS, 5.0)
    pe = res["residual"]
    assert pe.episodes == len(SEEDS)
    assert not np.any(pe.metrics["violated_any"]), pe.termination
    assert not np.any(pe.metrics["failed"]), pe.termination
    assert np.all(np.isfinite(pe.metrics["formation_rms_m"]))


@pytest.mark.slow
@pytest.mark.parametrize("scenario, bound", [("paper", 1.10), ("combined_mismatch", 1.05)])
def test_shipped_checkpoint_holds_the_steady_state_for_60s(scenario, bound):
    """60 s (the scenario's horizon), 4 held-out seeds: no violation, and the last-10-s
    interception and formation errors at most ``bound`` times the expert's on the same seeds
    (1.10 do-no-harm on the nominal plant, 1.05 under mismatch)."""
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    seeds = tuple(range(100_000, 100_004))
    res = rl_eval.evaluate({"expert": PolicySpec("expert"), "residual": sb3_spec(SHIPPED)}, scenario, seeds,
                           keep_example=False)
    ex, rl = res["expert"], res["residual"]
    assert rl.episodes == len(seeds)
    assert not np.any(rl.metrics["violated_any"]), rl.termination
    assert not np.any(rl.metrics["failed"]), rl.termination
    for key in ("interception_ss_m", "formation_ss_m"):
        mine, theirs = float(np.mean(rl.metrics[key])), float(np.mean(ex.metrics[key]))
        assert mine <= bound * theirs, f"{scenario} {key}: residual {mine:.4f} m, expert {theirs:.4f} m"


def test_evaluate_script_defaults_to_the_shipped_checkpoint(tmp_path):
    mod = load_script(os.path.join("agents", "evaluate.py"), "evaluate_script")
    assert os.path.samefile(mod.SHIPPED_RESIDUAL, SHIPPED)
    notes: list[str] = []
    args = mod.Args(policies=("residual",), episodes=1, out=str(tmp_path), safety_off=True)
    specs = mod.build_specs(args, notes)
    assert set(specs) == {"residual", "residual[safety off]"}
    assert specs["residual"].model_dir == mod.SHIPPED_RESIDUAL
    assert specs["residual[safety off]"].env_kwargs["safety"].enabled is False
    assert any("shipped checkpoint" in n for n in notes)


MARL = {algo: os.path.join(ROOT, "agents", "checkpoints", f"{algo}_paper")
        for algo in ("ippo", "mappo", "ppo_lagrangian")}


@pytest.mark.parametrize("algo", sorted(MARL))
def test_shipped_learner_checkpoints_are_small_and_what_they_say(algo):
    folder = MARL[algo]
    for name in ("policy.pt", "normalizer.npz", "config.json", "manifest.json", "selection.json", "timing.json"):
        assert os.path.isfile(os.path.join(folder, name)), (folder, name)
    total = sum(os.path.getsize(os.path.join(folder, f)) for f in os.listdir(folder))
    assert total < 1_000_000, f"{folder} is {total} bytes"
    cfg = read_run_config(folder)
    assert (cfg["algo"], cfg["scenario"], cfg["action_mode"]) == (algo, "paper", "velocity")
    assert cfg["observe_time"] is False


def test_evaluate_script_flies_the_shipped_learners(tmp_path):
    mod = load_script(os.path.join("agents", "evaluate.py"), "evaluate_script")
    notes: list[str] = []
    args = mod.Args(policies=tuple(sorted(MARL)), episodes=1, out=str(tmp_path))
    specs = mod.build_specs(args, notes)
    assert {k: v.model_dir for k, v in specs.items()} == MARL


@pytest.mark.slow
def test_shipped_learners_fly_paper_for_60s():
    """Each shipped from-scratch learner flies ``paper`` for its 60 s on held-out seeds: every
    episode reaches the time limit (no collision or overturn) with finite errors; IPPO's within
    1 m of the target and 0.15 m of the formation over the last 10 s (the task), with no violation."""
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    seeds = tuple(range(100_000, 100_004))
    res = rl_eval.evaluate({algo: sb3_spec(folder) for algo, folder in MARL.items()}, "paper", seeds,
                           keep_example=False)
    for algo in MARL:
        pe = res[algo]
        assert pe.episodes == len(seeds)
        assert np.all(pe.metrics["survived"]), (algo, pe.termination)
        assert not np.any(pe.metrics["violated_collision"] | pe.metrics["violated_overturn"]), algo
        assert np.all(pe.metrics["end_time_s"] >= 60.0 - 1e-6), algo
        for key in ("formation_ss_m", "interception_ss_m"):
            assert np.all(np.isfinite(pe.metrics[key])), (algo, key)
    # IPPO (role features, the leader's target term; 50 held-out seeds: last 10 s 0.146 m and
    # 0.029 m, no violation of any kind) flies the task: the from-scratch bar in every episode
    ippo = res["ippo"].metrics
    assert np.all(ippo["flies_task"]), (ippo["interception_ss_m"], ippo["formation_ss_m"])
    assert not np.any(ippo["violated_any"])


def test_evaluate_script_skips_a_shipped_checkpoint_that_cannot_fly_the_scenario(tmp_path):
    """The shipped checkpoints observe the paper formation's two neighbour slots: on the tetrahedron
    (three) the defaults are skipped with a note, and a model folder given for it is refused."""
    mod = load_script(os.path.join("agents", "evaluate.py"), "evaluate_script")
    notes: list[str] = []
    args = mod.Args(policies=("expert", "residual", *sorted(MARL)), scenario="tetrahedron", episodes=1,
                    out=str(tmp_path))
    assert set(mod.build_specs(args, notes)) == {"expert"}
    assert sum("cannot fly 'tetrahedron'" in n for n in notes) == 1 + len(MARL)
    with pytest.raises(SystemExit, match="neighbour slots"):
        mod.build_specs(mod.Args(policies=("ippo",), scenario="tetrahedron", ippo_model=(MARL["ippo"],),
                                 out=str(tmp_path)), [])
