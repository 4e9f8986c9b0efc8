"""Small deterministic envs for the tests."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class TickEnv(gym.Env):
    """Counts ticks. The observation is ``[tick, last action]``; the reward of a tick is its number;
    the episode terminates at ``terminate_at`` ticks, or truncates at ``truncate_at``. Every applied
    action is kept in ``applied``."""

    metadata = {"render_modes": []}

    def __init__(self, terminate_at: int = 100, truncate_at: int = 1000):
        self.observation_space = spaces.Box(0, 1000, (2,), np.float32)
        self.action_space = spaces.Discrete(3)
        self.terminate_at = terminate_at
        self.truncate_at = truncate_at
        self.tick = 0
        self.applied: list[int] = []

    def _obs(self, action: int) -> np.ndarray:
        return np.array([self.tick, action], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.tick = 0
        self.applied = []
        return self._obs(0), {}

    def step(self, action):
        self.tick += 1
        self.applied.append(int(action))
        return (
            self._obs(int(action)),
            float(self.tick),
            self.tick >= self.terminate_at,
            self.tick >= self.truncate_at,
            {"tick": self.tick},
        )


class SpaceEnv(gym.Env):
    """Random observations of any space, drawn from the env's own ``np_random``; ends after 20 steps."""

    metadata = {"render_modes": []}

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space):
        self.observation_space = observation_space
        self.action_space = action_space
        self.steps = 0

    def _sample(self):
        self.observation_space.seed(int(self.np_random.integers(2**31)))
        self.last_obs = self.observation_space.sample()
        return self.last_obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.steps = 0
        return self._sample(), {}

    def step(self, action):
        assert self.action_space.contains(action)
        self.steps += 1
        return self._sample(), float(self.np_random.normal()), self.steps >= 20, False, {}


IMAGE = spaces.Box(0, 255, (36, 36, 3), np.uint8)
VECTOR = spaces.Box(-1.0, 1.0, (4,), np.float32)
SPACE_CASES = {
    "discrete-action-box-obs": (VECTOR, spaces.Discrete(4)),
    "multidiscrete-action-dict-obs": (
        spaces.Dict({"position": VECTOR, "door": spaces.Discrete(3)}),
        spaces.MultiDiscrete([3, 2]),
    ),
    "box-action-image-obs": (IMAGE, spaces.Box(-1.0, 1.0, (2,), np.float32)),
}

gym.register("OpCostTest-Space-v0", entry_point="tests.envs:SpaceEnv")
