"""What an evaluation trace records about the env at each step.

A row of ``traces.csv`` is one step, that is one decision of the gate and the actor: the facts of
the state in which they were taken (before the step; ``x``, ``obstacle_distance``, ...), the
``pathway`` chosen, whether it ``observed``, the env ``action``, the rewards, and the facts of the
state after the step (``next_x``, ``next_obstacle_distance``, ...): the state that pathway perceived,
or predicted (a pathway of several ticks perceives after the first; the facts are after the last).

* ``env_facts``: the agent's position and direction in MiniGrid; the distance to the nearest obstacle
  in Dynamic-Obstacles; in MultiRoom, whether the agent is on or facing a door and the distance to
  the nearest door.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from minigrid.envs import DynamicObstaclesEnv, MultiRoomEnv
from minigrid.minigrid_env import MiniGridEnv

__all__ = ["env_facts", "obstacle_distance", "door_distance", "at_door"]


def env_facts(env: gym.Env) -> dict[str, Any]:
    """The facts of the module's docstring about ``env``'s current state (none for other envs)."""
    unwrapped = env.unwrapped
    facts: dict[str, Any] = {}
    if isinstance(unwrapped, MiniGridEnv):
        facts["x"], facts["y"] = (int(v) for v in unwrapped.agent_pos)
        facts["dir"] = int(unwrapped.agent_dir)
    if isinstance(unwrapped, DynamicObstaclesEnv):
        facts["obstacle_distance"] = obstacle_distance(unwrapped)
    if isinstance(unwrapped, MultiRoomEnv):
        facts["at_door"] = int(at_door(unwrapped))
        facts["door_distance"] = door_distance(unwrapped)
    return facts


def obstacle_distance(env: DynamicObstaclesEnv) -> int:
    """Manhattan distance from the agent to the nearest obstacle of a Dynamic-Obstacles env."""
    x, y = env.agent_pos
    positions = (obstacle.cur_pos for obstacle in env.obstacles)
    return min(abs(int(x) - int(ox)) + abs(int(y) - int(oy)) for ox, oy in positions)


def door_distance(env: MultiRoomEnv) -> int:
    """Manhattan distance from the agent to the nearest door of a MultiRoom env."""
    grid = env.grid
    x, y = (int(v) for v in env.agent_pos)
    doors = [(i % grid.width, i // grid.width) for i, cell in enumerate(grid.grid) if cell is not None and cell.type == "door"]
    return min(abs(x - dx) + abs(y - dy) for dx, dy in doors)


def at_door(env: MultiRoomEnv) -> bool:
    """Whether the agent of a MultiRoom env stands on or faces a door cell."""
    here = env.grid.get(*env.agent_pos)
    ahead = env.grid.get(*env.front_pos)
    return any(cell is not None and cell.type == "door" for cell in (here, ahead))

