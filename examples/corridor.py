"""A small env of your own: walk a corridor to its far end, while a gust pushes you back now and then.

Registered on import, so the command line takes it as Gymnasium's ``module:EnvId``:

    opcost train corridor:Corridor-v0 --steps 10000 --out runs/corridor
"""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class Corridor(gym.Env):
    """Walk right from cell 0 to cell ``length - 1`` (``is_success``) within ``4 * length`` steps.
    Actions: 0 steps left, 1 steps right. The observation is the agent's cell, one-hot. With
    probability ``gust`` a step pushes the agent back a cell, so a prediction of where it stands
    drifts from the truth unless it observes."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, length: int = 8, gust: float = 0.2, render_mode: str | None = None):
        if length < 2:
            raise ValueError(f"length must be >= 2, actual value: {length!r}")
        if not 0 <= gust <= 1:
            raise ValueError(f"gust must be a probability in [0, 1], actual value: {gust!r}")
        self.length, self.gust, self.render_mode = length, gust, render_mode
        self.observation_space = spaces.Box(0.0, 1.0, (length,), np.float32)
        self.action_space = spaces.Discrete(2)
        self.position = self.steps = 0

    def _observation(self) -> np.ndarray:
        cells = np.zeros(self.length, np.float32)
        cells[self.position] = 1.0
        return cells

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.position = self.steps = 0
        return self._observation(), {}

    def step(self, action):
        self.steps += 1
        self.position = int(np.clip(self.position + (1 if action == 1 else -1), 0, self.length - 1))
        if self.np_random.random() < self.gust:
            self.position = max(self.position - 1, 0)
        terminated = self.position == self.length - 1
        truncated = not terminated and self.steps >= 4 * self.length
        info = {"is_success": terminated} if terminated or truncated else {}
        return self._observation(), float(terminated), terminated, truncated, info

    def render(self) -> np.ndarray:
        row = np.full((16, 16 * self.length, 3), 230, np.uint8)
        row[:, 16 * (self.length - 1):] = (46, 160, 67)  # the goal
        row[4:12, 16 * self.position + 4:16 * self.position + 12] = (30, 30, 30)
        return row


gym.register("Corridor-v0", entry_point=Corridor)
