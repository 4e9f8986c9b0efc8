"""``RandomGate``: the observational-dropout baseline, a gate that observes with a fixed probability."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from opcost_gym.wrapper import OpCostWrapper  # noqa: F401  (used by the example)

__all__ = ["RandomGate"]


class RandomGate(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """Replaces the pathway of every action of an ``OpCostWrapper`` env by a random draw: the first
    predicting pathway with probability ``predict_probability``, else the first observing one. The
    agent's own gate choice is ignored; its env action is kept. Draws come from ``self.np_random``.

    Example:
        >>> import gymnasium as gym
        >>> env = RandomGate(OpCostWrapper(gym.make("CartPole-v1")), predict_probability=1.0)
        >>> _ = env.reset(seed=0)
        >>> env.step([0, 1])[4]["observed"]
        False
    """

    def __init__(self, env: gym.Env, predict_probability: float):
        gym.utils.RecordConstructorArgs.__init__(self, predict_probability=predict_probability)
        gym.ActionWrapper.__init__(self, env)
        if not 0.0 <= predict_probability <= 1.0:
            raise ValueError(f"predict_probability must lie in [0, 1], actual value: {predict_probability!r}")
        if not isinstance(env.action_space, gym.spaces.MultiDiscrete):
            raise TypeError(f"RandomGate needs an OpCostWrapper with a MultiDiscrete action space, actual: {env.action_space}")
        pathways = env.get_wrapper_attr("pathways")
        if all(p.observes for p in pathways):
            raise ValueError("RandomGate needs a pathway with observes=False to predict with")
        self.predict_probability = float(predict_probability)
        self._observe_op = next(i for i, p in enumerate(pathways) if p.observes)
        self._predict_op = next(i for i, p in enumerate(pathways) if not p.observes)

    def action(self, action):
        action = np.array(action)
        action[0] = self._predict_op if self.np_random.random() < self.predict_probability else self._observe_op
        return action
