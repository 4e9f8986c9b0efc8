"""Wrapper overhead: steps per second of an env wrapped in OpCostWrapper against the raw env.

The two are stepped in alternating rounds in one process, so both see the same machine load, and the
ratio is the median of the per-round ratios. The wrapped env alternates observe and predict;
on MiniGrid it also carries the ``MiniGridAdapter`` that drops the mission text. A second raw env,
stepped in the same rounds, gives the ratio of two identical envs: the run's resolution.

    python benchmarks/wrapper_overhead.py --rounds 20 --steps 2000
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import minigrid  # noqa: F401  (registers the MiniGrid ids)
import numpy as np

import opcost_gym
from opcost_gym.envs.minigrid import MiniGridAdapter

ENV_IDS = ("MiniGrid-Dynamic-Obstacles-8x8-v0", "CartPole-v1")


def steps_per_second(env: gym.Env, actions: list) -> float:
    env.reset(seed=0)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - start)


def measure(env_id: str, rounds: int, steps: int) -> dict[str, float]:
    raw = gym.make(env_id)
    second_raw = gym.make(env_id)
    inner = gym.make(env_id)
    if env_id.startswith("MiniGrid"):
        inner = MiniGridAdapter(inner)  # drops the mission text, which cannot be masked
    wrapped = opcost_gym.OpCostWrapper(inner)
    actions = [int(a) for a in np.random.default_rng(0).integers(raw.action_space.n, size=steps)]
    # made before the clock starts, as the raw env's are: (pathway, action) arrays as SB3 passes them
    wrapped_actions = [np.array([i % 2, action]) for i, action in enumerate(actions)]
    raw_rates, wrapped_rates, second_raw_rates = [], [], []
    for _ in range(rounds):
        raw_rates.append(steps_per_second(raw, actions))
        wrapped_rates.append(steps_per_second(wrapped, wrapped_actions))
        second_raw_rates.append(steps_per_second(second_raw, actions))
    return {
        "raw": statistics.median(raw_rates),
        "wrapped": statistics.median(wrapped_rates),
        "ratio": statistics.median(w / r for w, r in zip(wrapped_rates, raw_rates)),
        "raw_ratio": statistics.median(s / r for s, r in zip(second_raw_rates, raw_rates)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=20, help="alternating rounds per env")
    parser.add_argument("--steps", type=int, default=2000, help="env steps per round")
    args = parser.parse_args()
    print(f"rounds={args.rounds} steps/round={args.steps} seed=0")
    print(f"{'env':36s} {'raw steps/s':>12s} {'wrapped steps/s':>16s} {'ratio':>6s}")
    for env_id in ENV_IDS:
        start = time.perf_counter()
        result = measure(env_id, args.rounds, args.steps)
        print(
            f"{env_id:36s} {result['raw']:12.0f} {result['wrapped']:16.0f} {result['ratio']:6.3f}"
            f"   (two raw envs {result['raw_ratio']:.3f}; {time.perf_counter() - start:.1f} s)"
        )


if __name__ == "__main__":
    main()
