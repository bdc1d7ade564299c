"""Run-folder records."""

from __future__ import annotations

import json

from quadformation_env.harness.runs import training_record


def _write(path, doc):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))


def test_training_record_of_a_run_its_best_and_a_resumed_run(tmp_path):
    run = tmp_path / "run"
    _write(run / "config.json", {"algo": "mappo", "scenario": "paper", "action_mode": "velocity"})
    _write(run / "timing.json", {"start_timesteps": 0, "end_timesteps": 3_000_000, "wall_s": 321.5})
    _write(run / "best" / "selection.json", {"timesteps": 2_500_000})
    _write(run / "best" / "config.json", {"algo": "mappo", "scenario": "paper", "action_mode": "velocity"})
    assert training_record(run / "best") == {"algo": "mappo", "scenario": "paper", "action_mode": "velocity",
                                             "selected_at": 2_500_000, "agent_steps": 3_000_000, "wall_s": 321.5}
    assert training_record(run)["selected_at"] is None  # the final model was not selected
    _write(run / "timing.json", {"start_timesteps": 1_000_000, "end_timesteps": 3_000_000, "wall_s": 200.0})
    assert training_record(run)["wall_s"] is None  # a resumed run's timing covers its last part only
    assert training_record(tmp_path / "nothing") == dict.fromkeys(
        ("algo", "scenario", "action_mode", "selected_at", "agent_steps", "wall_s"))
