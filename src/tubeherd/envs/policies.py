"""Policies that score on the same episodes as a learned one, and a rollout.

:class:`MPCPolicy` is the paper's MPC (the environment's own stage controllers, through
:meth:`TubeHerdEnv.mpc_action`); :class:`RandomPolicy` draws uniform actions, the floor.
:func:`rollout` plays one episode of a policy ``policy(obs) -> action``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["Episode", "MPCPolicy", "RandomPolicy", "rollout"]


class MPCPolicy:
    """The MPC as a policy of ``env`` (a :class:`TubeHerdEnv` or a wrapper of one): it
    reads the environment's current observation, not the encoded one it is given.

    In a vector environment, ``np.stack(vec.call("mpc_action"))`` gives its actions.
    """

    def __init__(self, env: gym.Env) -> None:
        self.env = env.unwrapped

    def __call__(self, obs: Any) -> np.ndarray:
        return self.env.mpc_action()


class RandomPolicy:
    """Uniform actions from ``space``, seeded."""

    def __init__(self, space: gym.spaces.Space, seed: int | None = None) -> None:
        self.space = space
        self.space.seed(seed)

    def __call__(self, obs: Any) -> np.ndarray:
        return self.space.sample()


@dataclass
class Episode:
    """One played episode."""

    ret: float
    steps: int
    outcome: str
    t: float
    terms: dict[str, float] = field(default_factory=dict)
    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)


def rollout(
    env: gym.Env,
    policy: Callable[[Any], np.ndarray],
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    *,
    max_steps: int | None = None,
) -> Episode:
    """Play one episode of ``policy`` from ``env.reset(seed=seed)``; ``max_steps`` cuts
    it short (outcome ``""``)."""
    obs, info = env.reset(seed=seed, options=options)
    ep = Episode(0.0, 0, "", info["t"])
    while max_steps is None or ep.steps < max_steps:
        action = np.asarray(policy(obs))
        obs, r, terminated, truncated, info = env.step(action)
        ep.actions.append(action)
        ep.rewards.append(r)
        ep.ret += r
        ep.steps += 1
        for k, v in info["reward_terms"].items():
            ep.terms[k] = ep.terms.get(k, 0.0) + v
        if terminated or truncated:
            ep.outcome = info["outcome"]
            break
    ep.t = info["t"]
    return ep
