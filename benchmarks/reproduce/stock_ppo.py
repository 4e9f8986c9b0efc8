"""Stock SB3 PPO on a raw continuous-control env, the reference for the two-stream agent's base:
trains each seed and writes its evaluation (episode ``i`` reset with seed ``10000 + i``, actions
sampled, as ``opcost eval`` does) to ``OUT/seed<S>.json``.

    python benchmarks/reproduce/stock_ppo.py Pendulum-v1 --steps 150000 --seeds 0 1 2 --out benchmarks/results/pendulum_seeds/stock_ppo
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from opcost_gym.experiment.evaluation import EVAL_SEED

# the RL Zoo's PPO settings for Pendulum-v1, without its state-dependent exploration
SETTINGS = dict(n_steps=1024, batch_size=64, gae_lambda=0.95, gamma=0.9, n_epochs=10, ent_coef=0.0, learning_rate=1e-3,
                clip_range=0.2)


def evaluate(model: PPO, env_id: str, episodes: int) -> list[float]:
    env, returns = gym.make(env_id), []
    model.set_random_seed(EVAL_SEED)
    for episode in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED + episode)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=False)
            obs, reward, terminated, truncated, _ = env.step(action)
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    return returns


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("env_id")
    parser.add_argument("--steps", type=int, default=150_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for seed in args.seeds:
        path = args.out / f"seed{seed}.json"
        if path.is_file():
            continue
        start = time.perf_counter()
        model = PPO("MlpPolicy", make_vec_env(args.env_id, n_envs=args.n_envs, seed=seed), seed=seed, device="cpu",
                    **SETTINGS)
        model.learn(args.steps)
        returns = evaluate(model, args.env_id, args.episodes)
        record = {"env_id": args.env_id, "seed": seed, "steps": args.steps, "n_envs": args.n_envs, "settings": SETTINGS,
                  "eval_seed": EVAL_SEED, "return_ext": float(np.mean(returns)), "returns": returns,
                  "train_seconds": time.perf_counter() - start}
        path.write_text(json.dumps(record, indent=2) + "\n")
        print(f"{args.env_id} seed {seed}: return {record['return_ext']:.1f} over {args.episodes} episodes")


if __name__ == "__main__":
    main()
