"""Adapters from the batched core to RL libraries (optional dependencies).

Nothing here is imported eagerly: ``import quadformation_env.wrappers`` costs nothing and
needs neither stable-baselines3 nor torch. The names below resolve on first access:

* :class:`~quadformation_env.wrappers.sb3.SB3VecEnv`: a stable-baselines3 ``VecEnv`` over
  ``B`` swarms, agents flattened into the batch (row ``b * N + i`` is agent ``i`` of swarm
  ``b``) for parameter sharing.
* :class:`~quadformation_env.wrappers.sb3.SingleAgentView`: one agent of one swarm as a
  ``gymnasium.Env`` (the view SB3's and Gymnasium's ``check_env`` run on).

Both live in :mod:`quadformation_env.wrappers.sb3`, which needs the ``rl`` extra
(``pip install "quadformation_env[rl]"``) and raises an ``ImportError`` naming it otherwise.
"""

from __future__ import annotations

_SB3_NAMES = ("SB3VecEnv", "SingleAgentView", "make_sb3_vec_env")

__all__ = list(_SB3_NAMES)


def __getattr__(name: str):
    if name in _SB3_NAMES:
        from . import sb3

        return getattr(sb3, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_SB3_NAMES))
