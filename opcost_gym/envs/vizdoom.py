"""The ViZDoom preset of the paper (section 3.3).

* ``DownscaleScreen``: averages blocks of the screen so a CPU encoder can read it.
* ``defend_center``: the entry point of ``OpCost-Vizdoom-DefendCenter-v0``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from opcost_gym.wrappers import OpCostWrapper

__all__ = ["DownscaleScreen", "defend_center"]


class DownscaleScreen(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Shrinks the ``screen`` of a ViZDoom observation by averaging ``factor`` x ``factor`` blocks.
    ``last_screen`` keeps the latest one, whether or not a pathway delivers it to the agent."""

    def __init__(self, env: gym.Env, factor: int = 2):
        gym.utils.RecordConstructorArgs.__init__(self, factor=factor)
        gym.ObservationWrapper.__init__(self, env)
        height, width, channels = env.observation_space["screen"].shape
        if factor < 1 or height % factor or width % factor:
            raise ValueError(f"factor must be >= 1 and divide the screen size {height}x{width}, actual value: {factor}")
        self.factor = factor
        self.last_screen = np.zeros(self.observation_space["screen"].shape, np.uint8)
        self.observation_space = spaces.Dict(
            {
                **env.observation_space.spaces,
                "screen": spaces.Box(0, 255, (height // factor, width // factor, channels), np.uint8),
            }
        )

    def observation(self, observation):
        screen = observation["screen"]
        h, w, c = screen.shape
        f = self.factor
        small = screen.reshape(h // f, f, w // f, f, c).mean(axis=(1, 3))
        self.last_screen = small.astype(np.uint8)
        return {**observation, "screen": self.last_screen.copy()}


def defend_center(frame_skip: int = 4, render_mode: str | None = None, **wrapper_kwargs) -> OpCostWrapper:
    """ViZDoom defend_the_center (paper 3.3): the agent stands at the centre of a circular room and
    turns and shoots at monsters that come from the walls. +1 per kill, -1 for dying; ammunition is
    limited. Actions are ``Discrete(4)`` (0 presses no button). Observations are the screen, rendered
    at 160x120 and averaged down to 80x60 (``screen``: 60x80x3 uint8), and the game variables (ammo,
    health). Each env step advances the game ``frame_skip`` tics (default 4). The other keywords go
    to ``OpCostWrapper``."""
    from vizdoom.gymnasium_wrapper.gymnasium_env_defns import VizdoomScenarioEnv

    env = VizdoomScenarioEnv(
        "defend_the_center.cfg",
        frame_skip=frame_skip,
        max_buttons_pressed=1,
        render_mode=render_mode,
        screen_resolution="RES_160X120",
    )
    return OpCostWrapper(DownscaleScreen(env, factor=2), **wrapper_kwargs)
