"""MiniGrid presets of the paper (sections 3.1 and 3.2).

* ``MiniGridAdapter``: drops the ``mission`` text (SB3 cannot take it), declares the grid's true
  bounds (so SB3's stock policies flatten it instead of taking it for pixels), sets
  ``info["is_success"]`` at episode end (a positive terminal reward) and offers a ``wait_action``
  for delay ticks.
* ``ProgressReward``: adds a reward for every cell the agent gets nearer the goal.
* ``dynamic_obstacles`` and ``multi_room``: the entry points of the registered ``OpCost-MiniGrid-*`` ids.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from minigrid.core.actions import Actions
from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX, STATE_TO_IDX
from minigrid.envs import DynamicObstaclesEnv, MultiRoomEnv

from opcost_gym.pathways import Pathway, UniformTicks
from opcost_gym.wrappers import OpCostWrapper

__all__ = ["MiniGridAdapter", "ProgressReward", "dynamic_obstacles", "multi_room", "goal_position"]

GRID_ID_BOUNDS = np.array([max(OBJECT_TO_IDX.values()), max(COLOR_TO_IDX.values()), max(STATE_TO_IDX.values())])


class MiniGridAdapter(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Drops the ``mission`` key and reports ``is_success`` on the last step of an episode.

    The ``image`` grid of object, colour and state ids is declared with its true upper bounds
    (10, 5, 2), not 255: SB3 then flattens it in ``MultiInputPolicy`` rather than running its pixel
    CNN on a 7x7 grid.

    ``wait_action`` (MiniGrid's ``done``, outside a narrowed action space such as Dynamic-Obstacles'
    three actions) is a tick in which the world moves and the agent stands: ``OpCostWrapper``'s
    ``delay_action="wait"``.
    """

    wait_action = int(Actions.done)

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        kept = {key: space for key, space in env.observation_space.spaces.items() if key != "mission"}
        image = kept["image"]
        kept["image"] = spaces.Box(0, np.broadcast_to(GRID_ID_BOUNDS, image.shape).astype(image.dtype),
                                   dtype=image.dtype)
        self.observation_space = spaces.Dict(kept)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        return {key: value for key, value in observation.items() if key != "mission"}

    def step(self, action):
        if action == self.wait_action:
            obs, reward, terminated, truncated, info = self._wait()
        else:
            obs, reward, terminated, truncated, info = super().step(action)
        if terminated or truncated:
            info = {**info, "is_success": bool(terminated and reward > 0)}
        return obs, reward, terminated, truncated, info

    def _wait(self):
        """MiniGrid's ``done`` does nothing but tick; an env with fewer actions would remap it, so its
        action space is widened for this one step."""
        minigrid_env = self.unwrapped
        narrowed = minigrid_env.action_space
        minigrid_env.action_space = spaces.Discrete(len(Actions))
        try:
            return super().step(self.wait_action)
        finally:
            minigrid_env.action_space = narrowed


def goal_position(env: gym.Env) -> tuple[int, int]:
    """The ``(x, y)`` of the goal square of a MiniGrid env."""
    grid = env.unwrapped.grid
    return next(
        (i % grid.width, i // grid.width)
        for i, cell in enumerate(grid.grid)
        if cell is not None and cell.type == "goal"
    )


class ProgressReward(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Adds ``scale`` for every cell the agent gets nearer the goal (and takes it off for every cell
    farther), in Manhattan distance to the goal square found at reset, so an episode's shaping sums
    to ``scale * (start distance - end distance)``."""

    def __init__(self, env: gym.Env, scale: float = 0.1):
        gym.utils.RecordConstructorArgs.__init__(self, scale=scale)
        gym.Wrapper.__init__(self, env)
        self.scale = float(scale)
        self._goal = (0, 0)
        self._distance = 0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._goal = goal_position(self.env)
        self._distance = self._goal_distance()
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        distance = self._goal_distance()
        reward = float(reward) + self.scale * (self._distance - distance)
        self._distance = distance
        return obs, reward, terminated, truncated, info

    def _goal_distance(self) -> int:
        x, y = self.env.unwrapped.agent_pos
        return abs(int(x) - self._goal[0]) + abs(int(y) - self._goal[1])


def dynamic_obstacles(
    size: int = 8,
    n_obstacles: int = 4,
    progress_reward: float = 0.1,
    max_steps: int | None = None,
    render_mode: str | None = None,
    delay_action: Any = "wait",
    observe_ticks: tuple[int, int] | None = None,
    **wrapper_kwargs,
) -> OpCostWrapper:
    """Dynamic-Obstacles (paper 3.1): reach the goal while obstacles move at random; a collision ends
    the episode with reward -1. Actions are ``Discrete(3)``: left, right, forward. The view is 7x7.

    ``progress_reward`` adds that much per cell nearer the goal (Manhattan distance), as the paper's
    env rewards progress; ``0`` switches it off. On the delay ticks of a slow pathway the obstacles
    move and the agent stands (``delay_action="wait"``; ``"repeat"`` repeats the step's action).
    ``observe_ticks=(low, high)`` makes observing take ``low`` to ``high`` ticks, drawn uniformly on
    every step (energy ``k``), in place of the default pathways. The other keywords go to
    ``OpCostWrapper``.
    """
    if observe_ticks is not None:
        if "pathways" in wrapper_kwargs:
            raise ValueError("give observe_ticks or pathways, not both")
        low, high = observe_ticks
        energy = float(wrapper_kwargs.get("k", 2))
        wrapper_kwargs["pathways"] = (Pathway("observe", UniformTicks(low, high), energy, True),
                                      Pathway("predict", 1, 1.0, False))
    env: gym.Env = DynamicObstaclesEnv(
        size=size, n_obstacles=n_obstacles, max_steps=max_steps, render_mode=render_mode
    )
    env = MiniGridAdapter(env)
    if progress_reward:
        env = ProgressReward(env, scale=progress_reward)
    return OpCostWrapper(env, delay_action=delay_action, **wrapper_kwargs)


def multi_room(
    n_rooms: int = 4,
    max_room_size: int = 5,
    max_steps: int | None = None,
    render_mode: str | None = None,
    delay_action: Any = "wait",
    **wrapper_kwargs,
) -> OpCostWrapper:
    """MultiRoom (paper 3.2): cross ``n_rooms`` rooms of at most ``max_room_size`` cells a side,
    opening each door, to the goal in the last room. Actions are MiniGrid's ``Discrete(7)``. On
    delay ticks the agent stands (``delay_action="wait"``). The other keywords go to ``OpCostWrapper``."""
    env: gym.Env = MultiRoomEnv(
        minNumRooms=n_rooms,
        maxNumRooms=n_rooms,
        maxRoomSize=max_room_size,
        max_steps=max_steps,
        render_mode=render_mode,
    )
    return OpCostWrapper(MiniGridAdapter(env), delay_action=delay_action, **wrapper_kwargs)
