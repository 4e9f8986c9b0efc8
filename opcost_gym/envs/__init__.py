"""The registered ``OpCost-*`` ids and ``make`` for wrapping any other Gymnasium id."""

from __future__ import annotations

import inspect

import gymnasium as gym

from opcost_gym.envs.family import family_of, spec_of
from opcost_gym.wrappers import OpCostWrapper

__all__ = ["register_envs", "make", "check_counts", "family_of", "OPCOST_IDS"]

_WRAPPER_KWARGS = tuple(name for name in inspect.signature(OpCostWrapper).parameters if name != "env")

OPCOST_IDS = (
    "OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0",
    "OpCost-MiniGrid-Dynamic-Obstacles-8x8-Async-v0",
    "OpCost-MiniGrid-Dynamic-Obstacles-8x8-RandomTicks-v0",
    "OpCost-MiniGrid-MultiRoom-N4-S5-v0",
    "OpCost-MiniGrid-MultiRoom-N6-S6-v0",
    "OpCost-MiniGrid-MultiRoom-N6-v0",
    "OpCost-Vizdoom-DefendCenter-v0",
    "OpCost-Vizdoom-DefendCenter-v1",
    "OpCost-Vizdoom-DefendCenter-Glance-v1",
    "OpCost-Vizdoom-DefendCenter-Async-v1",
    "OpCost-ALE-Breakout-v5",
    "OpCost-ALE-Pong-v5",
    "OpCost-Tracking-v0",
)


def check_counts(**counts: tuple[object, int]) -> None:
    """``ValueError`` naming the first of a preset's ``counts`` (``name=(value, least)``) that is not an
    integer of at least ``least`` (the inner env would fail an ``assert`` deep inside, or accept it)."""
    for name, (value, least) in counts.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ValueError(f"{name} must be an integer >= {least}, actual value: {value!r}")


def register_envs() -> None:
    """Registers the paper's envs; every wrapper keyword (``lam``, ``k``, ...) passes through ``make``."""
    # ---------------- MiniGrid ----------------
    gym.register(
        id="OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0",
        entry_point="opcost_gym.envs.minigrid:dynamic_obstacles",
        kwargs={"size": 8, "n_obstacles": 4},
    )
    gym.register(  # observing takes k = 2 ticks, in which the obstacles move on and the agent stands
        id="OpCost-MiniGrid-Dynamic-Obstacles-8x8-Async-v0",
        entry_point="opcost_gym.envs.minigrid:dynamic_obstacles",
        kwargs={"size": 8, "n_obstacles": 4, "asynchronous": True},
    )
    gym.register(  # observing takes 1 to 3 ticks, drawn uniformly on every step
        id="OpCost-MiniGrid-Dynamic-Obstacles-8x8-RandomTicks-v0",
        entry_point="opcost_gym.envs.minigrid:dynamic_obstacles",
        kwargs={"size": 8, "n_obstacles": 4, "observe_ticks": (1, 3)},
    )
    gym.register(
        id="OpCost-MiniGrid-MultiRoom-N4-S5-v0",
        entry_point="opcost_gym.envs.minigrid:multi_room",
        kwargs={"n_rooms": 4, "max_room_size": 5},
    )
    gym.register(
        id="OpCost-MiniGrid-MultiRoom-N6-S6-v0",
        entry_point="opcost_gym.envs.minigrid:multi_room",
        kwargs={"n_rooms": 6, "max_room_size": 6},
    )
    gym.register(
        id="OpCost-MiniGrid-MultiRoom-N6-v0",
        entry_point="opcost_gym.envs.minigrid:multi_room",
        kwargs={"n_rooms": 6, "max_room_size": 10},
    )
    # ---------------- ViZDoom ----------------
    gym.register(
        id="OpCost-Vizdoom-DefendCenter-v0",
        entry_point="opcost_gym.envs.vizdoom:defend_center",
        kwargs={"frame_skip": 4},
    )
    gym.register(  # v0 with the game variables scaled into [0, 1]
        id="OpCost-Vizdoom-DefendCenter-v1",
        entry_point="opcost_gym.envs.vizdoom:defend_center",
        kwargs={"frame_skip": 4, "scale_game_variables": True},
    )
    gym.register(  # v1 with a third pathway, a glance at a small grey screen
        id="OpCost-Vizdoom-DefendCenter-Glance-v1",
        entry_point="opcost_gym.envs.vizdoom:defend_center",
        kwargs={"frame_skip": 4, "scale_game_variables": True, "glance": True},
    )
    gym.register(  # v1 where observing takes k = 2 steps of 4 tics, in which the monsters advance
        id="OpCost-Vizdoom-DefendCenter-Async-v1",
        entry_point="opcost_gym.envs.vizdoom:defend_center",
        kwargs={"frame_skip": 4, "scale_game_variables": True, "asynchronous": True, "delay_action": 0},
    )
    # ---------------- a task with a computable optimum ----------------
    gym.register(id="OpCost-Tracking-v0", entry_point="opcost_gym.envs.tracking:tracking")
    # ---------------- Atari (ale-py) ----------------
    for game in ("Breakout", "Pong"):
        gym.register(id=f"OpCost-ALE-{game}-v5", entry_point="opcost_gym.envs.atari:atari", kwargs={"game": game})


def make(env_id: str, **kwargs) -> gym.Env:
    """Makes ``env_id`` as a cost-augmented env.

    A registered ``OpCost-*`` id is made as it is. Any other id is made with the keywords that are
    not the wrapper's, then wrapped in ``OpCostWrapper`` with the rest, over what its family adapts
    (``MiniGridAdapter`` for a MiniGrid id: no mission text, ``is_success`` at episode end).

    Examples:
        >>> import opcost_gym
        >>> env = opcost_gym.make("CartPole-v1", k=3, lam=0.1)
        >>> env.unwrapped.spec.id, env.get_wrapper_attr("lam")
        ('CartPole-v1', 0.1)
    """
    if env_id in gym.registry and str(gym.registry[env_id].entry_point).startswith("opcost_gym"):
        return gym.make(env_id, **kwargs)
    wrapper_kwargs = {key: kwargs.pop(key) for key in _WRAPPER_KWARGS if key in kwargs}
    spec_of(env_id)  # registers a MiniGrid or ALE id not yet imported, as for the command line
    env = gym.make(env_id, **kwargs)
    return OpCostWrapper(family_of(env).adapt(env), **wrapper_kwargs)
