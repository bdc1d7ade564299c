"""The harness: flying policies over seeds, measuring the flights, training, and the files.

Modules, each importing only those listed above it (no import circle):

* :mod:`~quadformation_env.harness.progress`: progress bars and status lines (tqdm).
* :mod:`~quadformation_env.harness.metrics`: edge errors, settle time, pair distances, t and
  Wilson intervals (numpy, scipy).
* :mod:`~quadformation_env.harness.runs`: a run folder on disk: file names, atomic writes,
  JSON, checkpoints and their verification, loading a trained model.
* :mod:`~quadformation_env.harness.cli`: command-line flags built from config dataclasses.
* :mod:`~quadformation_env.harness.policies`: :class:`~quadformation_env.harness.policies.PolicySpec`
  (what flies, through which action interface) and the batched actors.
* :mod:`~quadformation_env.harness.rollout`: the rollout recorder: one policy spec over a batch
  of seeds, its time series on one time grid and its per-step constraint signals.
* :mod:`~quadformation_env.harness.evaluation`: the expert's logged single rollout (the
  ``docs/controller.md`` §12 metrics) and its batched Monte Carlo.
* :mod:`~quadformation_env.harness.rl_eval`: policies compared on the same seeds (metrics,
  summaries, tables, figures), checkpoint selection.
* :mod:`~quadformation_env.harness.scenario_report`: the expert across the scenario library.
* :mod:`~quadformation_env.harness.training`: PPO training (stable-baselines3) on the batched core.
* :mod:`~quadformation_env.harness.residual_study`: trained residuals against the expert.
* :mod:`~quadformation_env.harness.plotting`, :mod:`~quadformation_env.harness.replay`: figures
  and interactive HTML replays.
* :mod:`~quadformation_env.harness.reliability`: the soak run (memory and step time over long runs).
* :mod:`~quadformation_env.harness.rllib_training`: multi-agent PPO with Ray RLlib on the batched
  core (the ``ray`` extra, imported inside its functions).
* :mod:`~quadformation_env.harness.distributed`: Monte Carlo, evaluation and the scenario table
  with their seeds split over Ray tasks.

Nothing is imported here: ``import quadformation_env.harness.metrics`` loads that module and
the ones it needs only.
"""
