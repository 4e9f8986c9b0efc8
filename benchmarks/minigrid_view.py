"""The MiniGrid presets' partial view: ``agent_view`` (``FastAgentView``) against MiniGrid's ``gen_obs``.

Both compute the observation of the same states, in alternating rounds in one process: the states
of a seeded random walk through each env, each timed with MiniGrid's ``gen_obs`` and then with
``agent_view``. Prints the microseconds per observation and the ratio, and then a whole env step of
the registered Dynamic-Obstacles id with MiniGrid's ``gen_obs`` and ``place_obj`` (which moves the
obstacles) and with ``FastAgentView``'s.

    python benchmarks/minigrid_view.py --rounds 5 --states 2000
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import gymnasium as gym
import numpy as np
from minigrid.envs import DynamicObstaclesEnv, MultiRoomEnv
from minigrid.minigrid_env import MiniGridEnv

import opcost_gym  # noqa: F401  (registers the ids)
from opcost_gym.envs.minigrid import FastAgentView, agent_view
from wrapper_overhead import steps_per_second

ENVS = {
    "Dynamic-Obstacles-8x8": lambda: DynamicObstaclesEnv(size=8, n_obstacles=4),
    "MultiRoom-N6": lambda: MultiRoomEnv(minNumRooms=6, maxNumRooms=6, maxRoomSize=10),
}
STEP_ID = "OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0"
STEP_METHODS = ("gen_obs", "place_obj")  # FastAgentView's, against MiniGrid's in the step rows


def walk(make, states: int) -> list[gym.Env]:
    """Deep copies of an env at each state of a seeded random walk."""
    env = make()
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(env.action_space.n, size=states)
    copies = []
    for action in actions:
        copies.append(copy.deepcopy(env))
        _, _, terminated, truncated, _ = env.step(int(action))
        if terminated or truncated:
            env.reset()
    return copies


def microseconds(view, envs: list) -> float:
    start = time.perf_counter()
    for env in envs:
        view(env)
    return (time.perf_counter() - start) / len(envs) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--states", type=int, default=2000, help="states per env, and env steps per round")
    args = parser.parse_args()
    print(f"rounds={args.rounds} states={args.states} seed=0")
    print(f"{'':46s} {'MiniGrid us':>11s} {'FastAgentView us':>16s} {'ratio':>6s}")
    for name, make in ENVS.items():
        envs = walk(make, args.states)
        plain, fast = [], []
        for _ in range(args.rounds):
            plain.append(microseconds(lambda env: MiniGridEnv.gen_obs(env)["image"], envs))
            fast.append(microseconds(agent_view, envs))
        print(f"{name + ' observation':46s} {statistics.median(plain):11.1f} {statistics.median(fast):16.1f} "
              f"{statistics.median(p / f for p, f in zip(plain, fast)):6.2f}")
    env = gym.make(STEP_ID)
    actions = [np.array([i % 2, a]) for i, a in enumerate(np.random.default_rng(0).integers(3, size=args.states))]
    fast_methods = {name: getattr(FastAgentView, name) for name in STEP_METHODS}
    plain, fast = [], []
    try:
        for _ in range(args.rounds):
            for name in STEP_METHODS:  # the same env, through MiniGrid's view and placement
                setattr(FastAgentView, name, getattr(MiniGridEnv, name))
            plain.append(1e6 / steps_per_second(env, actions))
            for name, method in fast_methods.items():
                setattr(FastAgentView, name, method)
            fast.append(1e6 / steps_per_second(env, actions))
    finally:
        for name, method in fast_methods.items():
            setattr(FastAgentView, name, method)
    print(f"{STEP_ID + ' step':46s} {statistics.median(plain):11.1f} {statistics.median(fast):16.1f} "
          f"{statistics.median(p / f for p, f in zip(plain, fast)):6.2f}")


if __name__ == "__main__":
    main()
