"""Training library and scripts (``quadformation_env.harness.training``, ``agents/train_*.py``): smoke runs,
outputs, resume, checkpoint integrity."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from _scripts import load_script  # noqa: E402

from quadformation_env.envs import ACTION_MODES  # noqa: E402
from quadformation_env.harness import rl_eval  # noqa: E402
from quadformation_env.harness.cli import parse_dataclass_args  # noqa: E402
from quadformation_env.harness.models import load_model  # noqa: E402
from quadformation_env.harness.runs import CheckpointError, latest_checkpoint, verify_checkpoint  # noqa: E402
from quadformation_env.harness.training import (  # noqa: E402
    RESUMABLE_FIELDS,
    TrainConfig,
    saved_config,
    train,
)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# 2 swarms x 3 agents = 6 rows; 256 steps a rollout = 1536 timesteps; 3000 -> 2 rollouts (3072).
QUICK = ["--num-envs", "2", "--n-steps", "256", "--batch-size", "512", "--n-epochs", "2",
         "--eval-seeds", "1000", "1001", "--eval-every", "1536", "--checkpoint-every", "1536", "--verbose", "0",
         "--torch-threads", "1"]


def run_script(script: str, *args: str) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "agents", script), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def progress_steps(out: str) -> list[int]:
    with open(os.path.join(out, "progress.csv"), newline="") as fh:
        return [int(float(r["time/total_timesteps"])) for r in csv.DictReader(fh)]


@pytest.fixture(scope="module")
def residual_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("runs") / "res")
    run_script("train_residual_ppo.py", "--scenario", "paper", "--timesteps", "3e3", "--seed", "0",
               "--residual-mode", "residual", "--residual-scale", "0.05", "--duration", "4", "--eval-duration", "2",
               "--out", out, *QUICK)
    return out


def test_residual_script_writes_and_reloads_its_outputs(residual_run):
    out = residual_run
    for name in ("config.json", "policy.pt", "normalizer.npz", "manifest.json", "progress.csv", "evaluations.json",
                 "timing.json", "best/policy.pt", "best/normalizer.npz", "best/config.json", "best/selection.json",
                 "best/manifest.json"):
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    cfg = saved_config(out)
    assert cfg.action_mode == "residual" and cfg.residual_scale == 0.05 and cfg.timesteps == 3000
    assert cfg.eval_seeds == (1000, 1001) and cfg.num_envs == 2 and cfg.log_std_init == -1.0
    assert cfg.observe_time is False
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert progress_steps(out) == [1536, 3072]
    with open(os.path.join(out, "evaluations.json")) as fh:
        evals = json.load(fh)
    assert [e["timesteps"] for e in evals] == [0, 1536, 3072]
    assert [int(d.split("_")[-1]) for d in sorted(os.listdir(os.path.join(out, "checkpoints")))] == [1536, 3072]
    assert verify_checkpoint(latest_checkpoint(out))["num_timesteps"] == 3072
    with open(os.path.join(out, "timing.json")) as fh:
        timing = json.load(fh)
    assert timing["end_timesteps"] == 3072 and 0.0 < timing["env_share"] < 1.0 and timing["steps_per_s"] > 0
    # TensorBoard events beside progress.csv (the rl extra installs tensorboard), with the
    # constraint and violation signals as scalars.
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = [f for f in os.listdir(out) if f.startswith("events.out.tfevents")]
    assert events, os.listdir(out)
    acc = EventAccumulator(out)
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"constraints/cost_rate", "constraints/cost_collision_rate", "constraints/cost_overturn_rate",
            "episodes/terminated_overturn", "eval/interception_mean_m"} <= tags, tags
    # The step-0 evaluation is the zero residual, i.e. the expert (hosted at the same agent step)
    # on the selection seeds.
    from quadformation_env.harness.policies import PolicySpec

    ref = rl_eval.run_policy(PolicySpec("expert", action_mode="residual", agent_dt=cfg.agent_dt), "paper",
                             (1000, 1001), 2.0, metric_dt=cfg.agent_dt)
    assert evals[0]["selection_key"] == list(rl_eval.selection_key(ref))
    # Reload the final and the best model and fly them through the harness.
    model, normalizer, config = load_model(out)
    assert model.num_timesteps == 3072 and normalizer is not None and config["action_mode"] == "residual"
    from quadformation_env.harness.policies import sb3_spec

    res = rl_eval.evaluate({"final": sb3_spec(out), "best": sb3_spec(os.path.join(out, "best"))}, "paper",
                           (7,), 1.0)
    assert res["final"].spec["action_mode"] == "residual"
    assert all(np.isfinite(res[k].metrics["formation_rms_m"]).all() for k in ("final", "best"))


def test_a_policy_flies_a_horizon_longer_than_its_training_one(residual_run):
    """The run trained on 4 s episodes (without the clock in its observation) is evaluated over
    10 s: it runs to the end and every metric, the steady-state ones included, is reported."""
    from quadformation_env.harness.policies import sb3_spec

    assert saved_config(residual_run).duration == 4.0
    res = rl_eval.evaluate({"residual": sb3_spec(os.path.join(residual_run, "best"))}, "paper", (7, 8), 10.0)
    pe = res["residual"]
    assert pe.spec["observe_time"] is False
    assert np.all(pe.metrics["end_time_s"] == pytest.approx(10.0))
    for name in ("interception_mean_m", "interception_ss_m", "formation_mean_m", "formation_ss_m"):
        assert np.all(np.isfinite(pe.metrics[name])), name
    assert len(pe.series["t"]) == round(10.0 / 0.2) + 1
    assert "reached the time limit" in res.markdown()


def test_resume_continues_the_step_count(residual_run, tmp_path):
    out = str(tmp_path / "res")
    shutil.copytree(residual_run, out)
    run_script("train_residual_ppo.py", "--out", out, "--timesteps", "6000", "--resume", "--verbose", "0")
    steps = progress_steps(out)
    assert steps == [1536, 3072, 4608, 6144]
    assert verify_checkpoint(latest_checkpoint(out))["num_timesteps"] == 6144
    with open(os.path.join(out, "evaluations.json")) as fh:
        assert [e["timesteps"] for e in json.load(fh)] == [0, 1536, 3072, 4608, 6144]
    model, _, _ = load_model(out)
    assert model.num_timesteps == 6144
    cfg = saved_config(out)
    assert cfg.timesteps == 6000 and cfg.eval_every == 1536  # saved values kept, --timesteps applied
    with open(os.path.join(out, "timing.json")) as fh:
        assert json.load(fh)["start_timesteps"] == 3072


def test_ppo_script_smoke(tmp_path):
    out = str(tmp_path / "ppo")
    run_script("train_ppo.py", "--timesteps", "3000", "--duration", "0.4", "--eval-duration", "0.2", "--out", out,
               *QUICK)
    cfg = saved_config(out)
    assert cfg.action_mode == "wrench" and cfg.residual_scale is None and cfg.zero_init is False
    model, normalizer, _ = load_model(os.path.join(out, "best"))
    assert model.observation_space.shape == (37,)  # wrench mode: no expert block; the clock removed
    assert progress_steps(out) == [1536, 3072]


def test_corrupt_checkpoint_is_refused(residual_run, tmp_path):
    out = str(tmp_path / "res")
    shutil.copytree(residual_run, out)
    ckpt = latest_checkpoint(out)
    cfg = saved_config(out, timesteps=6000, verbose=0)
    model_zip = os.path.join(ckpt, "policy.pt")
    with open(model_zip, "rb") as fh:
        data = fh.read()
    with open(model_zip, "wb") as fh:  # truncated
        fh.write(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="policy.pt.*truncated"):
        verify_checkpoint(ckpt)
    with pytest.raises(CheckpointError, match="refusing"):
        train(cfg, resume=True)
    with open(model_zip, "wb") as fh:  # same size, one byte flipped
        fh.write(data[:100] + bytes([data[100] ^ 1]) + data[101:])
    with pytest.raises(CheckpointError, match="SHA-256"):
        load_model(ckpt)
    with open(model_zip, "wb") as fh:
        fh.write(data)
    assert verify_checkpoint(ckpt)["num_timesteps"] == 3072
    with open(os.path.join(ckpt, "state.json"), "w") as fh:
        fh.write('{"num_timesteps": 30')
    with pytest.raises(CheckpointError, match="corrupt"):
        train(cfg, resume=True)
    os.remove(os.path.join(ckpt, "state.json"))
    with pytest.raises(CheckpointError, match="lacks state.json"):
        verify_checkpoint(ckpt)
    os.remove(os.path.join(ckpt, "manifest.json"))
    with pytest.raises(CheckpointError, match="not a model folder"):
        verify_checkpoint(ckpt)
    assert progress_steps(out) == [1536, 3072] and saved_config(out).timesteps == 3000  # nothing was touched


def test_fresh_run_refuses_an_existing_folder_and_resume_a_changed_config(residual_run):
    cfg = saved_config(residual_run)
    with pytest.raises(FileExistsError, match="resume"):
        train(cfg)
    with pytest.raises(ValueError, match="num_envs"):
        train(dataclasses.replace(cfg, num_envs=4), resume=True)
    with pytest.raises(ValueError, match="may change only"):
        saved_config(residual_run, num_envs=4)


def test_train_config_validation():
    assert TrainConfig().zero_init and TrainConfig().residual
    assert not TrainConfig(action_mode="wrench").zero_init
    for mode in ACTION_MODES:
        assert TrainConfig(action_mode=mode).residual == mode.startswith("residual")
    with pytest.raises(ValueError, match="action_mode"):
        TrainConfig(action_mode="velocity_typo")
    with pytest.raises(ValueError, match="timesteps"):
        TrainConfig(timesteps=0)
    with pytest.raises(TypeError, match="unknown"):
        TrainConfig.from_dict({"nope": 1})
    with pytest.raises(ValueError, match="env_threads"):
        TrainConfig(env_threads=0)
    assert "threads" not in TrainConfig().env_kwargs() and TrainConfig(env_threads=2).env_kwargs()["threads"] == 2
    assert "env_threads" in RESUMABLE_FIELDS  # the results do not depend on it


def test_dataclass_cli():
    @dataclasses.dataclass
    class Args:
        timesteps: int = 10
        """total steps"""
        scale: float | None = 0.5
        """a scale"""
        arch: tuple[int, ...] = (64, 64)
        """layers"""
        resume: bool = False
        """continue"""
        name: str = "x"
        """a name"""

    a = parse_dataclass_args(Args, ["--timesteps", "2e6", "--scale", "None", "--arch", "32", "16", "--resume"])
    assert (a.timesteps, a.scale, a.arch, a.resume, a.name) == (2_000_000, None, (32, 16), True, "x")
    from quadformation_env.harness.cli import given_fields

    assert given_fields(a) == {"timesteps", "scale", "arch", "resume"}
    assert given_fields(Args(name="y")) == {"name"}
    with pytest.raises(SystemExit):
        parse_dataclass_args(Args, ["--timesteps", "1.5"])


def test_evaluate_script_smoke(residual_run, tmp_path):
    pytest.importorskip("matplotlib")
    out = str(tmp_path / "eval")
    proc = run_script("evaluate.py", "--policies", "expert", "expert_retuned", "residual", "ppo", "hover",
                      "--episodes", "2", "--duration", "1", "--scenario", "paper", "--model",
                      os.path.join(residual_run, "best"), "--retuned-k-t", "1.0", "--learning-curves", residual_run,
                      "--out", out)
    assert "ppo: skipped" in proc.stdout and "smoke run" in proc.stdout
    for name in ("results.md", "results.csv", "episodes.csv", "results.json", "series.npz", "bars.png",
                 "trajectories.png", "learning_curves.png"):
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    with open(os.path.join(out, "results.json")) as fh:
        data = json.load(fh)
    assert list(data["policies"]) == ["expert", "expert_retuned", "residual", "hover"]
    assert data["seeds"] == [rl_eval.HELD_OUT_BASE, rl_eval.HELD_OUT_BASE + 1]
    assert data["policies"]["residual"]["spec"]["action_mode"] == "residual"
    assert data["policies"]["expert_retuned"]["spec"]["gains"] == {"k_T": 1.0}


def _evaluate_script():
    return load_script(os.path.join("agents", "evaluate.py"), "evaluate_script")


def test_evaluate_refuses_two_model_folders_with_one_label():
    mod = _evaluate_script()
    assert mod.model_labels("residual", ("runs/a/best",)) == ["residual"]
    assert mod.model_labels("residual", ("runs/s0/best", "runs/s1")) == ["residual[s0]", "residual[s1]"]
    for clash in (("runs/a/best", "runs/a/checkpoints/step_100"), ("x/run", "y/run/best")):
        with pytest.raises(SystemExit, match="both be labelled"):
            mod.model_labels("residual", clash)


def test_killed_run_resumes_from_its_last_complete_checkpoint(tmp_path):
    """SIGKILL a training run mid-flight; --resume continues from the newest complete checkpoint
    with its step count and normaliser statistics, whatever the kill interrupted."""
    import signal
    import time

    out = str(tmp_path / "killed")
    cmd = [sys.executable, os.path.join(ROOT, "agents", "train_residual_ppo.py"), "--scenario", "paper",
           "--timesteps", "3e4", "--seed", "3", "--residual-mode", "residual", "--duration", "4",
           "--eval-duration", "2", "--out", out, *QUICK]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 240
        while time.time() < deadline:
            ck = latest_checkpoint(out) if os.path.isdir(os.path.join(out, "checkpoints")) else None
            if ck is not None and verify_checkpoint(ck)["num_timesteps"] >= 3072:
                break
            time.sleep(0.2)
        else:
            raise AssertionError("no checkpoint appeared")
        time.sleep(0.7)  # land the kill somewhere inside the next rollout or checkpoint write
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    ck = latest_checkpoint(out)
    state = verify_checkpoint(ck)  # the newest complete checkpoint is intact
    with np.load(os.path.join(ck, "normalizer.npz")) as z:
        saved_count = float(z["obs_count"])
    left = os.path.join(out, "checkpoints", ".tmp_step_999999_killed")  # as a kill inside a checkpoint write leaves
    os.makedirs(left, exist_ok=True)
    run_script("train_residual_ppo.py", "--out", out, "--timesteps", str(state["num_timesteps"] + 1536),
               "--resume", "--verbose", "0")
    with open(os.path.join(out, "timing.json")) as fh:
        assert json.load(fh)["start_timesteps"] == state["num_timesteps"]
    steps = progress_steps(out)
    assert steps == sorted(set(steps)) and steps[-1] == state["num_timesteps"] + 1536
    assert not any(name.startswith((".tmp_", ".old_")) for d in (out, os.path.join(out, "checkpoints"))
                   for name in os.listdir(d))  # the resume removed what the kill left
    # The resumed normaliser continued from the checkpoint's statistics, not from scratch: its
    # sample count is the checkpoint's plus the 1536 new rows (and one reset's 6 rows at most).
    with np.load(os.path.join(latest_checkpoint(out), "normalizer.npz")) as z:
        after_count = float(z["obs_count"])
    assert saved_count + 1536 <= after_count <= saved_count + 1536 + 12


def test_reward_target_changes_only_the_training_reward():
    import quadformation_env as qf
    from quadformation_env.envs import FormationSim
    from quadformation_env.envs.signals import W_TARGET
    from quadformation_env.harness.policies import trained_spec

    base = TrainConfig(scenario="combined_mismatch", action_mode="residual_velocity", out_dir="unused")
    cfg = dataclasses.replace(base, reward_target=1.0)
    assert "reward" not in base.env_kwargs()
    w = cfg.env_kwargs()["reward"]
    sc = qf.make_scenario("combined_mismatch")
    assert w == dataclasses.replace(sc.reward, target=1.0) and w.formation == sc.reward.formation
    assert trained_spec(cfg, model_dir="run").core_kwargs() == trained_spec(base, model_dir="run").core_kwargs()
    kw = {k: v for k, v in cfg.env_kwargs().items() if k != "action_mode"}
    core = FormationSim(qf.make_scenario("combined_mismatch", **{k: v for k, v in kw.items() if k == "reward"}), 1,
                        action_mode="residual_velocity")
    assert core.parts["signals"].weights[W_TARGET] == 1.0


def test_common_metric_dt():
    from quadformation_env.harness.policies import PolicySpec
    from quadformation_env.harness.rl_eval import METRIC_DT, common_metric_dt

    assert common_metric_dt([PolicySpec("expert", action_mode="wrench")]) == METRIC_DT
    specs = [PolicySpec("expert", action_mode="wrench"), PolicySpec("hover", action_mode="wrench", agent_dt=0.2)]
    assert common_metric_dt(specs) == 0.2
    with pytest.raises(ValueError, match="no common grid"):
        common_metric_dt([PolicySpec("hover", action_mode="wrench", agent_dt=0.03)])


def test_the_recipe_starts_without_sb3s_minibatch_warning_and_names_its_minibatches():
    import warnings

    from quadformation_env.harness.training import _make_env, make_model, minibatch_note

    config = TrainConfig()  # the recipe: 300 steps x 32 swarms x 3 agents = 28 800 samples, minibatch 2048
    venv, _ = _make_env(config, 0)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            make_model(config, venv)
        assert not [w for w in caught if "mini-batch" in str(w.message)]
    finally:
        venv.close()
    assert minibatch_note(28_800, 2048) == ("14 minibatches of 2,048 and a last one of 128 per epoch "
                                            "(--batch-size 1920 would divide the rollout)")
    assert minibatch_note(1536, 512) == "3 minibatches of 512 per epoch"
    assert TrainConfig().verbose == 0  # SB3's table only with --verbose 1
