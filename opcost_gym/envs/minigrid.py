"""MiniGrid presets of the paper (sections 3.1 and 3.2).

* ``MiniGridAdapter``: drops the ``mission`` text (SB3 cannot take it), declares the grid's true
  bounds (so SB3's stock policies flatten it instead of taking it for pixels), sets
  ``info["is_success"]`` at episode end (a positive terminal reward) and offers a ``wait_action``
  for delay ticks.
* ``ProgressReward``: adds a reward for every cell the agent gets nearer the goal.
* ``FastAgentView``: MiniGrid's partial view computed from a table of cells, the same image faster.
* ``dynamic_obstacles`` and ``multi_room``: the entry points of the registered ``OpCost-MiniGrid-*`` ids.
* ``FAMILY``: the trace facts (``grid_facts``: position, obstacle and door distances), the video's
  grid beside the agent's view, and the ``episode_paths`` figure.
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from minigrid.core.actions import Actions
from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX, STATE_TO_IDX
from minigrid.core.world_object import Wall
from minigrid.envs import DynamicObstaclesEnv, MultiRoomEnv

from opcost_gym.envs import check_counts
from opcost_gym.envs.family import BOTH_COLOUR, OBSERVE_COLOUR, PREDICT_COLOUR, EnvFamily
from opcost_gym.pathways import Pathway, UniformTicks
from opcost_gym.wrappers import OpCostWrapper

__all__ = ["MiniGridAdapter", "ProgressReward", "FastAgentView", "agent_view", "dynamic_obstacles", "multi_room",
           "goal_position", "grid_facts", "obstacle_distance", "door_distance", "at_door", "episode_paths", "FAMILY"]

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


_EMPTY_CODE = (OBJECT_TO_IDX["empty"], 0, 0)
_UNSEEN_CODE = (OBJECT_TO_IDX["unseen"], 0, 0)
_OUTSIDE = Wall()  # what MiniGrid's slice puts beyond the grid's edge


@cache
def _view_table(size: int) -> list[list[tuple[int, int]]]:
    """For each agent direction, the ``(x, y)`` offset from the view's top corner behind each cell of
    the view, the view's cells in ``(x, y)`` order: MiniGrid's slice turned left ``direction + 1`` times."""
    table = []
    for direction in range(4):
        grid = [[(x, y) for y in range(size)] for x in range(size)]
        for _ in range(direction + 1):
            turned = [[(0, 0)] * size for _ in range(size)]
            for x in range(size):
                for y in range(size):
                    turned[y][size - 1 - x] = grid[x][y]
            grid = turned
        table.append([grid[x][y] for x in range(size) for y in range(size)])
    return table


def agent_view(env) -> np.ndarray:
    """The ``image`` of a MiniGrid env's ``gen_obs``: the agent's ``agent_view_size`` square view of
    object, colour and state ids, unseen cells behind walls and closed doors zeroed (unless the env
    sees through walls), the carried object at the agent's cell."""
    size = env.agent_view_size
    top_x, top_y, _, _ = env.get_view_exts()
    grid = env.grid
    width, height, cells = grid.width, grid.height, grid.grid
    view = []
    for dx, dy in _view_table(size)[env.agent_dir]:
        x, y = top_x + dx, top_y + dy
        view.append(cells[y * width + x] if 0 <= x < width and 0 <= y < height else _OUTSIDE)
    agent = (size // 2) * size + size - 1  # the view's cell (size // 2, size - 1)
    visible = None if env.see_through_walls else _visible_cells(view, size, agent)
    view[agent] = env.carrying
    codes = [_EMPTY_CODE if cell is None else cell.encode() for cell in view]
    if visible is not None:
        codes = [code if seen else _UNSEEN_CODE for code, seen in zip(codes, visible)]
    return np.array(codes, np.uint8).reshape(size, size, 3)


def _visible_cells(view: list, size: int, agent: int) -> list[bool]:
    """MiniGrid's ``Grid.process_vis`` on a view held in ``(x, y)`` order (cell ``x * size + y``)."""
    visible = [False] * (size * size)
    visible[agent] = True
    opaque = [cell is not None and not cell.see_behind() for cell in view]
    for y in reversed(range(size)):
        for x in range(size - 1):
            cell = x * size + y
            if visible[cell] and not opaque[cell]:
                visible[cell + size] = True
                if y > 0:
                    visible[cell + size - 1] = visible[cell - 1] = True
        for x in reversed(range(1, size)):
            cell = x * size + y
            if visible[cell] and not opaque[cell]:
                visible[cell - size] = True
                if y > 0:
                    visible[cell - size - 1] = visible[cell - 1] = True
    return visible


class FastAgentView:
    """Mixin for a MiniGrid env class: ``gen_obs`` through ``agent_view`` instead of MiniGrid's sliced,
    turned and encoded sub-grids: the same observation in about a third of the time. ``place_obj``
    (Dynamic-Obstacles moves every obstacle with it on every step) compares a cell with the agent's
    as a pair instead of through ``np.array_equal``: the same draws, the same cell."""

    def gen_obs(self):
        return {"image": agent_view(self), "direction": self.agent_dir, "mission": self.mission}

    def place_obj(self, obj, top=None, size=None, reject_fn=None, max_tries=math.inf):
        top = (0, 0) if top is None else (max(top[0], 0), max(top[1], 0))
        width, height = self.grid.width, self.grid.height
        size = (width, height) if size is None else size
        agent = None if self.agent_pos is None else tuple(self.agent_pos)
        tries = 0
        while True:
            if tries > max_tries:
                raise RecursionError("rejection sampling failed in place_obj")
            tries += 1
            pos = (self._rand_int(top[0], min(top[0] + size[0], width)),
                   self._rand_int(top[1], min(top[1] + size[1], height)))
            if self.grid.get(*pos) is None and pos != agent and not (reject_fn and reject_fn(self, pos)):
                break
        self.grid.set(pos[0], pos[1], obj)
        if obj is not None:
            obj.init_pos = obj.cur_pos = pos
        return pos


class FastDynamicObstaclesEnv(FastAgentView, DynamicObstaclesEnv):
    """MiniGrid's ``DynamicObstaclesEnv`` with ``FastAgentView``."""


class FastMultiRoomEnv(FastAgentView, MultiRoomEnv):
    """MiniGrid's ``MultiRoomEnv`` with ``FastAgentView``."""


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
    check_counts(size=(size, 4), n_obstacles=(n_obstacles, 0))
    if observe_ticks is not None:
        if "pathways" in wrapper_kwargs:
            raise ValueError("give observe_ticks or pathways, not both")
        low, high = observe_ticks
        energy = float(wrapper_kwargs.get("k", 2))
        wrapper_kwargs["pathways"] = (Pathway("observe", UniformTicks(low, high), energy, True),
                                      Pathway("predict", 1, 1.0, False))
    env: gym.Env = FastDynamicObstaclesEnv(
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
    check_counts(n_rooms=(n_rooms, 1), max_room_size=(max_room_size, 4))
    env: gym.Env = FastMultiRoomEnv(
        minNumRooms=n_rooms,
        maxNumRooms=n_rooms,
        maxRoomSize=max_room_size,
        max_steps=max_steps,
        render_mode=render_mode,
    )
    return OpCostWrapper(MiniGridAdapter(env), delay_action=delay_action, **wrapper_kwargs)


# ---------------- the family: trace facts, video, figures ----------------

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


def grid_facts(env: gym.Env) -> dict[str, Any]:
    """The agent's ``x``, ``y`` and ``dir``; in Dynamic-Obstacles the ``obstacle_distance``; in
    MultiRoom whether the agent is ``at_door`` (on or facing one) and the ``door_distance``."""
    world = env.unwrapped
    facts: dict[str, Any] = {"x": int(world.agent_pos[0]), "y": int(world.agent_pos[1]), "dir": int(world.agent_dir)}
    if isinstance(world, DynamicObstaclesEnv):
        facts["obstacle_distance"] = obstacle_distance(world)
    if isinstance(world, MultiRoomEnv):
        facts["at_door"] = int(at_door(world))
        facts["door_distance"] = door_distance(world)
    return facts


def grid_and_view(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    """The whole grid, the agent's view highlighted, beside the agent's rendered point of view."""
    world = env.unwrapped
    return world.get_full_render(highlight=True, tile_size=world.tile_size), world.get_pov_render(world.tile_size)


def episode_paths(rows: list[dict[str, Any]], report: dict[str, Any], env: gym.Env, episodes: int = 8):
    """The first ``episodes`` evaluation episodes on the rendered grid at their start; each visited
    cell coloured by the decisions made there: observe, predict, or both. ``None`` where the trace
    rows record no grid positions."""
    import matplotlib.pyplot as plt

    rows = [row for row in rows if row.get("x") is not None]
    if not rows:
        return None
    shown = sorted({row["episode"] for row in rows})[:episodes]
    columns = min(4, len(shown))
    lines = (len(shown) + columns - 1) // columns
    fig, axes = plt.subplots(lines, columns, figsize=(4 * columns, 4 * lines), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, episode in zip(axes.flat, shown):
        env.reset(seed=report["seed"] + episode)
        frame = env.render()
        tile = frame.shape[0] // env.unwrapped.height
        ax.imshow(frame)
        decisions: dict[tuple[int, int], set[int]] = {}
        steps = [row for row in rows if row["episode"] == episode]
        for row in steps:
            decisions.setdefault((row["x"], row["y"]), set()).add(row["observed"])
        for (x, y), kinds in decisions.items():
            colour = BOTH_COLOUR if len(kinds) == 2 else OBSERVE_COLOUR if 1 in kinds else PREDICT_COLOUR
            ax.add_patch(plt.Rectangle((x * tile, y * tile), tile, tile, color=colour, alpha=0.55))
        rate = 1 - np.mean([row["observed"] for row in steps])
        ax.set_title(f"episode {episode}: {len(steps)} steps, predicts {rate:.0%}", fontsize=9)
    handles = [plt.Rectangle((0, 0), 1, 1, color=c, alpha=0.55) for c in (OBSERVE_COLOUR, PREDICT_COLOUR, BOTH_COLOUR)]
    fig.legend(handles, ["observe", "predict", "both"], loc="lower center", ncol=3)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return fig


FAMILY = EnvFamily(
    "minigrid",
    facts=grid_facts,
    draw=grid_and_view,
    figure_facts=("obstacle_distance", "door_distance"),
    figures=(episode_paths,),
    adapt=MiniGridAdapter,
)
