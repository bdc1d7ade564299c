"""From-scratch multi-agent and constrained learners on stable-baselines3: IPPO, MAPPO, PPO-Lagrangian.

Every learner is decentralised at execution: one shared actor maps each agent's own
observation to its action (the rows of :class:`~quadformation_env.wrappers.sb3.SB3VecEnv`).
They differ in what trains that actor:

==================  =============================================================================
``algo``            what
==================  =============================================================================
``ippo``            SB3 ``PPO`` with parameter sharing: actor and critic see the agent's own
                    observation (the ``MlpPolicy`` of :func:`~quadformation_env.harness.training.make_model`)
``mappo``           SB3 ``PPO`` with :class:`CentralCriticPolicy`: the adapter appends the
                    swarm's agent-relative global state (``global_state=True``,
                    :mod:`quadformation_env.wrappers.central_state`, ``18 N + 6`` numbers) to
                    each row; the critic reads the whole row, the actor only its first
                    ``actor_obs_dim`` columns (the agent's own observation)
``ppo_lagrangian``  :class:`PPOLagrangian`: PPO with a cost critic on the env's per-agent
                    ``cost`` info (Safety-Gymnasium's convention) and a multiplier ``lambda``
                    learned by dual ascent on a per-episode cost budget
==================  =============================================================================

Role features
=============

One shared actor flies the leader, which must chase the target, and the followers, which must
ignore it and hold their distances; a plain MLP has to learn that switch from one of its ~40
inputs. With ``role_features`` (:class:`~quadformation_env.harness.training.TrainConfig`) the
network's input is ``[o, g o]``, ``g = 1`` on the leader's rows (its ``LEADER`` column, positive
after the observation normalisation) and 0 on the followers': the parameters stay shared and
every agent still acts on its own observation, but the leader's behaviour has weights of its
own. :class:`RoleFeatures` is that features extractor (``ippo``, ``ppo_lagrangian``);
:class:`CentralCriticPolicy` applies the same map to its actor's columns.

PPO-Lagrangian
==============

Per agent row, ``c_t`` is the step's ``info["cost"]`` (the number of the four constraints
violated during the step, 0..4; ``docs/environment.md``), plus, on the step that terminates
the episode (a collision or an overturn; not a truncation at the time limit),
``termination_cost * (episode_steps - steps taken)``: the episode is charged as if
``termination_cost`` constraints stayed violated for the agent steps it lost. The constraint
is ``J_c = E[sum_t c_t over an episode] <= cost_budget`` (per-episode, undiscounted, as
Safety-Gymnasium's ``cost_limit``). Safety-Gymnasium's episodes never end on a violation;
here they do, and without that charge a per-episode sum is smallest for an episode that ends
early: a pilot on ``paper`` without it learned to collide (every held-out episode) at a
multiplier of about 20.
After each rollout:

1. ``J_c`` is measured as the mean summed cost of the agent-episodes that ended in the rollout
   (none ended: ``lambda`` is left as it is);
2. dual ascent: ``lambda <- max(0, lambda + lagrangian_lr * (J_c - cost_budget))``
   (:func:`dual_update`);
3. a cost critic ``V_c`` (its own MLP and Adam optimiser, :class:`CostActorCriticPolicy`) gives
   cost advantages ``A_c`` by GAE with the reward's ``gamma`` and ``gae_lambda`` (truncated
   episodes bootstrapped with ``V_c`` of the terminal observation, as SB3 does for the value);
4. the policy is updated by SB3's clipped PPO loss on the combined advantage
   ``(A_r - lambda A_c) / (1 + lambda)``, with ``A_r`` standardised over the rollout and
   ``A_c`` centred (OmniSafe's ``PPOLag``); SB3's per-minibatch normalisation is off;
5. ``V_c`` is fitted to the cost returns (``n_epochs`` passes of MSE over the rollout's
   minibatches).

``lambda`` is saved in ``model.zip`` (the model attribute ``lagrange_multiplier``), as is the
cost critic's optimiser, so a resumed run continues with both. The multiplier, the measured
episode cost and the budget are logged as ``lagrangian/multiplier``,
``lagrangian/episode_cost`` and ``lagrangian/budget``.

Why SB3 extensions and not a library
====================================

The training harness (run folders, resume, selection, TensorBoard, evaluation) is built on
SB3's ``PPO``, ``VecNormalize`` and the batched adapter. A centralised critic is an SB3 policy
whose two networks read different columns, and PPO-Lagrangian is PPO plus a cost critic,
one scalar and a changed advantage: a few hundred lines here keep one code path, one
checkpoint format and the adapter's throughput, where BenchMARL/TorchRL or OmniSafe bring
their own env interfaces, loggers and checkpoint layouts.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

__all__ = ["ALGOS", "algo_class", "dual_update"]
"""The names that import without stable-baselines3; ``CentralCriticPolicy``, ``CostActorCriticPolicy``,
``RoleFeatures`` and ``PPOLagrangian`` are module attributes built on first access (they subclass
SB3's and torch's classes)."""

ALGOS = ("ippo", "mappo", "ppo_lagrangian")
"""The learners :class:`~quadformation_env.harness.training.TrainConfig` ``algo`` names."""


def dual_update(multiplier: float, episode_cost: float, budget: float, lr: float) -> float:
    """One dual-ascent step: ``max(0, multiplier + lr * (episode_cost - budget))``."""
    return max(0.0, float(multiplier) + float(lr) * (float(episode_cost) - float(budget)))


def _split_arch(net_arch) -> tuple[list[int], list[int]]:
    if isinstance(net_arch, dict):
        return list(net_arch.get("pi", [])), list(net_arch.get("vf", []))
    return list(net_arch), list(net_arch)


def _mlp(in_dim: int, hidden: list[int], activation_fn):
    from torch import nn

    layers, last = [], in_dim
    for h in hidden:
        layers += [nn.Linear(last, h), activation_fn()]
        last = h
    return nn.Sequential(*layers), last


def _role_gate(th, x, leader_column: int):
    """``[x, g x]`` with ``g = 1`` where ``x[:, leader_column] > 0`` (the leader's rows), else 0."""
    g = (x[..., leader_column : leader_column + 1] > 0).to(x.dtype)
    return th.cat([x, g * x], dim=-1)


@functools.cache
def _policy_classes():
    import torch as th
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from torch import nn

    class RoleFeatures(BaseFeaturesExtractor):
        """Features ``[o, g o]`` of an observation ``o`` (``(M, D)`` -> ``(M, 2 D)``), ``g = 1`` on
        rows whose column ``leader_column`` is positive (the leader's), else 0."""

        def __init__(self, observation_space, leader_column: int) -> None:
            dim = int(observation_space.shape[0])
            if not 0 <= int(leader_column) < dim:
                raise ValueError(f"leader_column {leader_column} is not a column of a ({dim},) observation")
            super().__init__(observation_space, 2 * dim)
            self.leader_column = int(leader_column)

        def forward(self, observations):
            return _role_gate(th, observations, self.leader_column)

    class _SplitExtractor(nn.Module):
        """Actor MLP on ``features[:, :actor_dim]`` (role-gated if ``leader_column`` is given),
        critic MLP on all ``feature_dim`` columns."""

        def __init__(self, actor_dim: int, feature_dim: int, net_arch, activation_fn, device,
                     leader_column: int | None = None) -> None:
            super().__init__()
            pi, vf = _split_arch(net_arch)
            self.actor_dim = int(actor_dim)
            self.leader_column = leader_column
            width = self.actor_dim * (1 if leader_column is None else 2)
            self.policy_net, self.latent_dim_pi = _mlp(width, pi, activation_fn)
            self.value_net, self.latent_dim_vf = _mlp(int(feature_dim), vf, activation_fn)
            self.to(device)

        def actor_input(self, own):
            return own if self.leader_column is None else _role_gate(th, own, self.leader_column)

        def forward(self, features):
            return self.forward_actor(features), self.forward_critic(features)

        def forward_actor(self, features):
            return self.policy_net(self.actor_input(features[..., : self.actor_dim]))

        def forward_critic(self, features):
            return self.value_net(features)

    class CentralCriticPolicy(ActorCriticPolicy):
        """An ``ActorCriticPolicy`` whose actor sees only the first ``actor_obs_dim`` columns.

        The observation is ``[own observation (actor_obs_dim), agent-relative global state]``
        (``SB3VecEnv(global_state=True)``); the value network reads all of it. Use the default
        flatten features extractor (no learned features), so nothing of the global part can
        reach the actor. :meth:`act_own` runs the actor on own observations alone (the
        executed, decentralised policy). With ``leader_column`` the actor reads the role
        features ``[o, g o]`` of its columns (see the module docstring).
        """

        def __init__(self, *args, actor_obs_dim: int, leader_column: int | None = None, **kwargs) -> None:
            self.actor_obs_dim = int(actor_obs_dim)
            self.leader_column = None if leader_column is None else int(leader_column)
            super().__init__(*args, **kwargs)

        def _build_mlp_extractor(self) -> None:
            if self.features_dim < self.actor_obs_dim:
                raise ValueError(f"observation has {self.features_dim} columns < actor_obs_dim {self.actor_obs_dim}")
            self.mlp_extractor = _SplitExtractor(self.actor_obs_dim, self.features_dim, self.net_arch,
                                                 self.activation_fn, self.device, self.leader_column)

        def _get_constructor_parameters(self) -> dict[str, Any]:
            return {**super()._get_constructor_parameters(), "actor_obs_dim": self.actor_obs_dim,
                    "leader_column": self.leader_column}

        def act_own(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
            """Actions ``(M, A)`` in the action box for own (normalised) observations ``(M, actor_obs_dim)``."""
            obs = np.asarray(obs, dtype=np.float32)
            if obs.ndim != 2 or obs.shape[1] != self.actor_obs_dim:
                raise ValueError(f"act_own takes observations (M, {self.actor_obs_dim}), got {obs.shape}")
            with th.no_grad():
                own = self.mlp_extractor.actor_input(th.as_tensor(obs, device=self.device))
                latent = self.mlp_extractor.policy_net(own)
                act = self._get_action_dist_from_latent(latent).get_actions(deterministic=deterministic)
            act = act.cpu().numpy()
            return np.clip(act, self.action_space.low, self.action_space.high)

    class CostActorCriticPolicy(ActorCriticPolicy):
        """``ActorCriticPolicy`` plus a cost value network ``cost_value_net`` (same hidden layers as
        the value network, on the same features) with its own optimiser ``cost_optimizer``
        (not part of ``optimizer``: the PPO loss never moves it)."""

        def _build(self, lr_schedule) -> None:
            super()._build(lr_schedule)
            _, vf = _split_arch(self.net_arch)
            body, last = _mlp(self.features_dim, vf, self.activation_fn)
            self.cost_value_net = nn.Sequential(body, nn.Linear(last, 1)).to(self.device)
            self.cost_optimizer = self.optimizer_class(self.cost_value_net.parameters(), lr=lr_schedule(1),
                                                       **self.optimizer_kwargs)

        def predict_cost_values(self, obs):
            """Cost values ``(M, 1)`` of observations (tensor ``(M, D)``)."""
            features = super(ActorCriticPolicy, self).extract_features(obs, self.vf_features_extractor)
            return self.cost_value_net(features)

    return CentralCriticPolicy, CostActorCriticPolicy, RoleFeatures


_POLICY_CLASSES = ("CentralCriticPolicy", "CostActorCriticPolicy", "RoleFeatures")


def __getattr__(name: str):
    if name in _POLICY_CLASSES:
        return _policy_classes()[_POLICY_CLASSES.index(name)]
    if name == "PPOLagrangian":
        return _lagrangian_class()
    raise AttributeError(name)


@functools.cache
def _lagrangian_class():
    import torch as th
    from gymnasium import spaces
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.utils import obs_as_tensor

    _, cost_policy, _ = _policy_classes()

    class _CostRecorder(BaseCallback):
        """The PPOLagrangian's part of a rollout, run by SB3's loop around the training's own
        callback ``inner``: each step's costs (``_step_costs``) before ``inner``'s step, and the
        rollout's end (``_end_rollout``) before ``inner``'s."""

        def __init__(self, algo, buf, inner) -> None:
            super().__init__()
            self.algo, self.buf, self.inner = algo, buf, inner
            algo._ended = []
            self.init_callback(algo)

        def update_child_locals(self, locals_) -> None:
            self.inner.update_locals(locals_)

        def _on_rollout_start(self) -> None:
            self.inner.on_rollout_start()

        def _on_step(self) -> bool:
            self.algo._step_costs(self.buf, self.locals["infos"], self.locals["dones"])
            return self.inner.on_step()

        def _on_rollout_end(self) -> None:
            self.algo._end_rollout(self.buf, self.locals["new_obs"], self.locals["dones"])
            self.inner.on_rollout_end()

    class PPOLagrangian(PPO):
        """PPO-Lagrangian (module docstring): SB3 ``PPO`` with a cost critic and a learned multiplier.

        Args:
            cost_budget: Budget of the expected summed cost of one agent-episode.
            lagrangian_lr: Step size of the dual ascent on the multiplier.
            lagrangian_init: Initial multiplier (>= 0).
            termination_cost: Cost per agent step the episode lost, charged on a row's terminating
                step (not on a truncation).
            episode_steps: Agent steps of a whole episode (``None``: no charge).
            cost_key: Info key of the per-row step cost.
            **kwargs: As for SB3 ``PPO`` (``normalize_advantage`` is always off: the combined
                advantage is built from the standardised reward advantage).
        """

        policy_aliases = {"MlpPolicy": cost_policy}

        def __init__(self, policy, env, *, cost_budget: float = 30.0, lagrangian_lr: float = 0.002,
                     lagrangian_init: float = 0.0, termination_cost: float = 0.0, episode_steps: int | None = None,
                     cost_key: str = "cost", **kwargs) -> None:
            if not (math.isfinite(lagrangian_init) and lagrangian_init >= 0):
                raise ValueError(f"lagrangian_init must be >= 0, got {lagrangian_init!r}")
            self.cost_budget = float(cost_budget)
            self.lagrangian_lr = float(lagrangian_lr)
            self.lagrange_multiplier = float(lagrangian_init)
            self.termination_cost = float(termination_cost)
            self.episode_steps = None if episode_steps is None else int(episode_steps)
            self.cost_key = str(cost_key)
            self.last_episode_cost = math.nan
            kwargs["normalize_advantage"] = False
            super().__init__(policy, env, **kwargs)

        @property
        def cost_buffer(self) -> dict[str, np.ndarray] | None:
            """The last rollout's cost arrays, ``(n_steps, n_envs)`` float32 each: ``costs`` (with the
            termination charge and the truncation bootstrap), the cost critic's ``values``, the cost
            GAE ``adv`` and the cost ``returns`` it regresses on; None before the first rollout (not
            saved with the model)."""
            return getattr(self, "_cost_buf", None)

        def _excluded_save_params(self) -> list[str]:
            return [*super()._excluded_save_params(), "_cost_buf", "_ep_cost", "_ep_steps", "_ended"]

        def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
            state, other = super()._get_torch_save_params()
            return [*state, "policy.cost_optimizer"], other

        def _cost_arrays(self, n_steps: int, n_envs: int) -> dict[str, np.ndarray]:
            buf = getattr(self, "_cost_buf", None)
            if buf is None or buf["costs"].shape != (n_steps, n_envs):
                buf = {k: np.zeros((n_steps, n_envs), np.float32) for k in ("costs", "values", "adv", "returns")}
                self._cost_buf = buf
            ep = getattr(self, "_ep_cost", None)
            if ep is None or ep.shape != (n_envs,):
                self._ep_cost = np.zeros(n_envs)
                self._ep_steps = np.zeros(n_envs, np.int64)
            return buf

        def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps: int) -> bool:
            """SB3's ``OnPolicyAlgorithm.collect_rollouts`` with a :class:`_CostRecorder` first among
            the callbacks: it takes each step's costs from the infos, and at the rollout's end the
            cost values, the dual update and the combined advantage."""
            if not isinstance(self.action_space, spaces.Box) or self.use_sde:
                raise NotImplementedError("PPOLagrangian supports Box actions without gSDE")
            recorder = _CostRecorder(self, self._cost_arrays(n_rollout_steps, env.num_envs), callback)
            return super().collect_rollouts(env, recorder, rollout_buffer, n_rollout_steps)

        def _step_costs(self, buf, infos, dones) -> None:
            """The step's costs (with the termination charge and the truncation bootstrap) into
            ``buf`` at the rollout buffer's position; the ended agent-episodes' costs into
            ``self._ended``."""
            costs = np.array([float(info.get(self.cost_key, 0.0)) for info in infos])
            self._ep_steps += 1
            if self.episode_steps is not None and self.termination_cost:
                for idx in np.flatnonzero(dones):
                    if not infos[idx].get("TimeLimit.truncated", False):
                        costs[idx] += self.termination_cost * max(0, self.episode_steps - int(self._ep_steps[idx]))
            self._ep_cost += costs
            self._ep_steps[dones] = 0
            for idx in np.flatnonzero(dones):
                self._ended.append(float(self._ep_cost[idx]))
                self._ep_cost[idx] = 0.0
                if infos[idx].get("terminal_observation") is not None and infos[idx].get("TimeLimit.truncated", False):
                    terminal_obs = self.policy.obs_to_tensor(infos[idx]["terminal_observation"])[0]
                    with th.no_grad():
                        costs[idx] += self.gamma * self.policy.predict_cost_values(terminal_obs)[0].item()
            buf["costs"][self.rollout_buffer.pos] = costs

        def _end_rollout(self, buf, new_obs, dones) -> None:
            """Cost values of the rollout's observations, the cost GAE, the dual update and the
            combined advantage ``(A_r - lambda A_c) / (1 + lambda)`` into the rollout buffer."""
            rb = self.rollout_buffer
            with th.no_grad():
                obs = obs_as_tensor(rb.observations.reshape(-1, *self.observation_space.shape), self.device)
                buf["values"][:] = self.policy.predict_cost_values(obs).cpu().numpy().reshape(buf["values"].shape)
                last = obs_as_tensor(new_obs, self.device)
                last_cost = self.policy.predict_cost_values(last).cpu().numpy().reshape(-1)
            self._cost_gae(rb, buf, last_cost, dones)
            if self._ended:
                self.last_episode_cost = float(np.mean(self._ended))
                self.lagrange_multiplier = dual_update(self.lagrange_multiplier, self.last_episode_cost,
                                                       self.cost_budget, self.lagrangian_lr)
            lam = self.lagrange_multiplier
            adv_r = (rb.advantages - rb.advantages.mean()) / (rb.advantages.std() + 1e-8)
            adv_c = buf["adv"] - buf["adv"].mean()
            rb.advantages = ((adv_r - lam * adv_c) / (1.0 + lam)).astype(np.float32)
            self.logger.record("lagrangian/multiplier", lam)
            self.logger.record("lagrangian/budget", self.cost_budget)
            self.logger.record("lagrangian/episodes", len(self._ended))
            if self._ended:
                self.logger.record("lagrangian/episode_cost", self.last_episode_cost)

        def _cost_gae(self, rollout_buffer, buf, last_values: np.ndarray, dones: np.ndarray) -> None:
            """GAE of the costs into ``buf["adv"]`` and ``buf["returns"]`` (SB3's recursion)."""
            starts = rollout_buffer.episode_starts
            n = buf["costs"].shape[0]
            gae = np.zeros_like(last_values, dtype=np.float64)
            for t in reversed(range(n)):
                if t == n - 1:
                    non_terminal, next_v = 1.0 - dones.astype(np.float64), last_values
                else:
                    non_terminal, next_v = 1.0 - starts[t + 1], buf["values"][t + 1]
                delta = buf["costs"][t] + self.gamma * next_v * non_terminal - buf["values"][t]
                gae = delta + self.gamma * self.gae_lambda * non_terminal * gae
                buf["adv"][t] = gae
            buf["returns"][:] = buf["adv"] + buf["values"]

        def train(self) -> None:
            """SB3's PPO update on the combined advantage, then the cost critic's regression."""
            buf = self._cost_buf
            # (n_steps, n_envs, D) step-major like buf, taken before PPO's get() flattens the buffer env-major
            obs = th.as_tensor(self.rollout_buffer.observations.reshape(-1, *self.observation_space.shape),
                               device=self.device)
            super().train()
            target = th.as_tensor(buf["returns"].reshape(-1), device=self.device)
            opt, losses = self.policy.cost_optimizer, []
            for _ in range(self.n_epochs):
                perm = th.randperm(len(target), device=self.device)
                for start in range(0, len(target), self.batch_size):
                    mb = perm[start : start + self.batch_size]
                    loss = th.nn.functional.mse_loss(self.policy.predict_cost_values(obs[mb]).flatten(), target[mb])
                    opt.zero_grad()
                    loss.backward()
                    th.nn.utils.clip_grad_norm_(self.policy.cost_value_net.parameters(), self.max_grad_norm)
                    opt.step()
                    losses.append(loss.item())
            self.logger.record("train/cost_value_loss", float(np.mean(losses)))

    return PPOLagrangian


def algo_class(algo: str | None):
    """The SB3 algorithm class that saves and loads a run of ``algo`` (``PPO`` or :class:`PPOLagrangian`)."""
    if algo == "ppo_lagrangian":
        return _lagrangian_class()
    from stable_baselines3 import PPO

    return PPO
