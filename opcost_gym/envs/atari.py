"""Atari 2600 games through ale-py (its wheels ship the ROMs), preset like the ViZDoom screen.

* ``GreyScreen``: ALE's grey screen averaged down by blocks, with the channel axis a CNN reads.
* ``atari``: the entry point of the registered ``OpCost-ALE-*`` ids.
* ``FAMILY``: the screen a trace keeps; the scene is ALE's colour render.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from opcost_gym.envs import check_counts
from opcost_gym.envs.family import EnvFamily, last_screen
from opcost_gym.views import block_mean
from opcost_gym.wrappers import OpCostWrapper

__all__ = ["GreyScreen", "atari", "FAMILY"]


class GreyScreen(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """ALE's ``(210, 160)`` grey screen averaged over ``factor`` x ``factor`` blocks, as
    ``(210 // factor, 160 // factor, 1)`` uint8; ``last_screen`` keeps the latest one, whether or not
    a pathway delivers it to the agent."""

    def __init__(self, env: gym.Env, factor: int = 2):
        gym.utils.RecordConstructorArgs.__init__(self, factor=factor)
        gym.ObservationWrapper.__init__(self, env)
        height, width = env.observation_space.shape
        if factor < 1 or height % factor or width % factor:
            raise ValueError(f"factor must be >= 1 and divide the screen size {height}x{width}, actual value: {factor}")
        self.factor = factor
        self.observation_space = spaces.Box(0, 255, (height // factor, width // factor, 1), np.uint8)
        self.last_screen = np.zeros(self.observation_space.shape, np.uint8)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        self.last_screen = block_mean(observation[..., None], self.factor, grey=True)
        return self.last_screen.copy()


def atari(game: str = "Breakout", frame_skip: int = 4, downscale: int = 2, sticky_actions: float = 0.25,
          max_steps: int | None = None, render_mode: str | None = None, **wrapper_kwargs) -> OpCostWrapper:
    """An Atari game (``ALE/<game>-v5``): ALE repeats each action ``frame_skip`` frames (with
    probability ``sticky_actions`` a frame repeats the previous action, v5's default), and the
    observation is the grey screen averaged down by ``downscale`` (2: ``105x80x1``). ``max_steps``
    truncates an episode after that many env steps. The minimal action set of the game. The other
    keywords go to ``OpCostWrapper``."""
    import ale_py

    check_counts(frame_skip=(frame_skip, 1), downscale=(downscale, 1))
    if not 0 <= sticky_actions <= 1:
        raise ValueError(f"sticky_actions must be a probability in [0, 1], actual value: {sticky_actions!r}")
    if max_steps is not None:
        check_counts(max_steps=(max_steps, 1))
    gym.register_envs(ale_py)
    if not isinstance(game, str) or f"ALE/{game}-v5" not in gym.registry:
        raise ValueError(f"game must name an ALE game (ALE/<game>-v5, e.g. 'Breakout'), actual value: {game!r}")
    env = gym.make(f"ALE/{game}-v5", obs_type="grayscale", frameskip=frame_skip,
                   repeat_action_probability=sticky_actions, render_mode=render_mode,
                   max_episode_steps=max_steps)
    return OpCostWrapper(GreyScreen(env, factor=downscale), **wrapper_kwargs)


FAMILY = EnvFamily("atari", screen=last_screen)
