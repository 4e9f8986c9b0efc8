"""What an evaluation trace records about the env at each step.

A row of ``traces.csv`` is one step, that is one decision of the gate and the actor: the facts of
the state in which they were taken (before the step; ``x``, ``obstacle_distance``, ...), the
``pathway`` chosen, whether it ``observed``, the env ``action``, the rewards, and the facts of the
state after the step (``next_x``, ``next_obstacle_distance``, ...): the state that pathway perceived,
or predicted (a pathway of several ticks perceives after the first; the facts are after the last).

* ``env_facts``: the agent's position and direction in MiniGrid; the distance to the nearest obstacle
  in Dynamic-Obstacles; in MultiRoom, whether the agent is on or facing a door and the distance to
  the nearest door; in ViZDoom, when its labels buffer is on (``defend_center(labels=True)``, which
  evaluation sets), the monsters on screen, the distance to the nearest and the height of the
  tallest on screen.
* ``trace_env_kwargs``: what evaluation adds to a run's env kwargs so that its traces hold those facts.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from minigrid.envs import DynamicObstaclesEnv, MultiRoomEnv
from minigrid.minigrid_env import MiniGridEnv

__all__ = ["env_facts", "trace_env_kwargs", "monsters_on_screen", "obstacle_distance", "door_distance", "at_door"]

PLAYER = "DoomPlayer"  # ViZDoom labels the player's own sprite too


def trace_env_kwargs(env_id: str) -> dict[str, Any]:
    """``{"labels": True}`` for the ViZDoom ids, whose traces then record the monsters on screen."""
    return {"labels": True} if str(gym.spec(env_id).entry_point).startswith("opcost_gym.envs.vizdoom") else {}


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
    if type(unwrapped).__module__.startswith("vizdoom") and unwrapped.game.is_labels_buffer_enabled():
        facts.update(monsters_on_screen(unwrapped))
    return facts


def monsters_on_screen(env) -> dict[str, Any]:
    """From a ViZDoom env's labels buffer: ``monsters_in_view``, the number of labelled objects on
    screen but the player; ``monster_distance``, the nearest one's distance from the player in map
    units; ``monster_height``, the tallest one's height on screen in pixels (``None`` for both where
    none is in view, or the episode is over)."""
    import vizdoom as vzd

    state = env.state
    monsters = [] if state is None else [label for label in state.labels if label.object_name != PLAYER]
    if not monsters:
        return {"monsters_in_view": 0, "monster_distance": None, "monster_height": None}
    x, y = (env.game.get_game_variable(v) for v in (vzd.GameVariable.POSITION_X, vzd.GameVariable.POSITION_Y))
    distance = min(((m.object_position_x - x) ** 2 + (m.object_position_y - y) ** 2) ** 0.5 for m in monsters)
    return {"monsters_in_view": len(monsters), "monster_distance": round(distance, 1),
            "monster_height": max(m.height for m in monsters)}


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

