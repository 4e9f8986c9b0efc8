"""Encoder calls saved against prediction rate: rollout-time policy steps of OpCostPolicy on a batch
of envs whose rows observe with probability 1 - p, for several prediction rates p, timed in one
process against p = 0 (always observe). Pixels (ViZDoom's 60x80 screen, Nature CNN) and MiniGrid
grids (2x2-conv CNN).

    python benchmarks/encoder_savings.py --n-envs 16 --repeats 200
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch as th
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.utils import obs_as_tensor

import opcost_gym  # noqa: F401  (registers the ids)
from opcost_gym.sb3 import OpCostPolicy

ENV_IDS = ("OpCost-Vizdoom-DefendCenter-v0", "OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0")
RATES = (0.0, 0.25, 0.5, 0.75, 0.9)


def batch(env: gym.Env, n_envs: int, predict_rate: float, rng: np.random.Generator) -> dict:
    obs, _ = env.reset(seed=0)
    stacked = {key: np.stack([value] * n_envs) for key, value in obs.items()}
    stacked["observed"] = (rng.random((n_envs, 1)) >= predict_rate).astype(np.int8)
    return stacked


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-envs", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (more than 1 contends with the envs on 2 cores)")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    th.manual_seed(0)
    print(f"n_envs={args.n_envs} repeats={args.repeats} seed=0 torch_threads={th.get_num_threads()}")
    print(f"{'env':34s} {'prediction rate':>15s} {'encoder calls/step':>19s} {'steps/s':>9s} {'speed-up':>9s}")
    for env_id in ENV_IDS:
        env = gym.make(env_id)
        policy = OpCostPolicy(env.observation_space, env.action_space, lambda _: 3e-4)
        policy.set_training_mode(False)
        hidden = th.zeros(1, args.n_envs, policy.hidden_size)
        states = RNNStates((hidden, hidden), (hidden, hidden))
        starts = th.zeros(args.n_envs)
        rng = np.random.default_rng(0)
        batches = {rate: [obs_as_tensor(batch(env, args.n_envs, rate, rng), "cpu") for _ in range(8)] for rate in RATES}
        timings: dict[float, list[float]] = {rate: [] for rate in RATES}
        calls: dict[float, float] = {}
        for _ in range(3):  # rounds, interleaving the rates
            for rate in RATES:
                policy.reset_counters()
                start = time.perf_counter()
                with th.no_grad():
                    for i in range(args.repeats):
                        policy(batches[rate][i % 8], states, starts)
                timings[rate].append(args.repeats * args.n_envs / (time.perf_counter() - start))
                calls[rate] = policy.encoder_calls / policy.rows_seen
        base = np.median(timings[0.0])
        for rate in RATES:
            speed = np.median(timings[rate])
            print(f"{env_id:34s} {rate:15.2f} {calls[rate]:19.3f} {speed:9.0f} {speed / base:9.2f}")
        env.close()


if __name__ == "__main__":
    main()
