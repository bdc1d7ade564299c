"""The scripts' command lines built from their config dataclasses."""

from __future__ import annotations

import dataclasses

import pytest
from _scripts import load_script

from quadformation_env.harness.cli import parse_dataclass_args

SCRIPTS = ["agents/evaluate.py", "agents/report_residual.py", "agents/sweep_rllib.py", "agents/train_marl.py",
           "agents/train_ppo.py", "agents/train_residual_ppo.py", "agents/train_rllib.py"]


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_flag_has_printable_help(script, capsys):
    """``--help`` prints every field's flag (a help text with a ``%`` in it must not break argparse)."""
    args = load_script(script, "script_under_test").Args
    with pytest.raises(SystemExit) as exc:
        parse_dataclass_args(args, ["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for f in dataclasses.fields(args):
        assert "--" + f.name.replace("_", "-") in out, f.name


def test_learning_curves_are_grouped_by_learner_and_mode():
    group = load_script("agents/evaluate.py", "evaluate_under_test").curve_group
    assert group({"algo": "ippo", "action_mode": "residual_velocity"}) == "residual_ppo (residual_velocity)"
    assert group({"algo": "ippo", "action_mode": "velocity"}) == "ippo (velocity)"
    assert group({"algo": "mappo", "action_mode": "velocity"}) == "mappo (velocity)"
    assert group({"algo": "ppo_lagrangian", "action_mode": "ctbr"}) == "ppo_lagrangian (ctbr)"
    assert group({"algo": "ippo", "action_mode": "velocity", "role_features": True,
                  "reward": ["target=1.2", "target_share=0"]}) == (
        "ippo (velocity, role features, target=1.2 target_share=0)")
    assert group({"algo": "ippo", "action_mode": "velocity", "role_features": False, "reward": []}) == "ippo (velocity)"


@pytest.mark.parametrize(("script", "flags", "match"), [
    ("agents/train_marl.py", ["--action-mode", "residual_velocity"], "is a residual on the expert"),
    ("agents/train_ppo.py", ["--action-mode", "residual"], "is a residual on the expert"),
    ("agents/train_residual_ppo.py", ["--residual-mode", "velocity"], "--residual-mode must be a residual mode"),
])
def test_training_scripts_refuse_the_other_family_of_modes_before_training(script, flags, match, tmp_path):
    mod = load_script(script, "script_under_test")
    args = parse_dataclass_args(mod.Args, [*flags, "--out", str(tmp_path / "run")])
    with pytest.raises(SystemExit, match=match):
        mod.main(args)
    assert not (tmp_path / "run").exists()


def test_residual_script_trains_on_the_2mm_formation_scale_and_reward_flags_replace_it():
    """The recipe's training reward: the scenario's with ``formation_scale`` 2 mm; a ``--reward``
    list replaces the default, and the selection/evaluation reward is never touched."""
    from quadformation_env.harness.cli import config_from_args
    from quadformation_env.harness.training import TrainConfig
    from quadformation_env.scenarios import make_scenario

    mod = load_script("agents/train_residual_ppo.py", "script_under_test")
    config = config_from_args(parse_dataclass_args(mod.Args, []), TrainConfig)
    assert config.reward == ("formation_scale=0.002",)
    reward = config.env_kwargs()["reward"]
    scenario_reward = make_scenario(config.scenario).reward
    assert reward.formation_scale == 0.002 and scenario_reward.formation_scale == 0.01
    assert dataclasses.replace(reward, formation_scale=0.01) == scenario_reward  # nothing else changed
    assert "formation_scale=0.002" in config.reward_note() and TrainConfig().reward_note() == ""
    config = config_from_args(parse_dataclass_args(mod.Args, ["--reward", "control=0.1"]), TrainConfig)
    assert config.env_kwargs()["reward"] == dataclasses.replace(scenario_reward, control=0.1)
