"""Train the two-stream agent on Dynamic-Obstacles, switch the prediction reward on once it succeeds,
and report success and prediction rate on 20 evaluation episodes.

    python examples/train_opcost_ppo.py --steps 150000
"""

import argparse

import gymnasium as gym
import numpy as np
from stable_baselines3.common.env_util import make_vec_env

import opcost_gym  # noqa: F401  (registers the ids)
from opcost_gym.experiment import episode_steps
from opcost_gym.sb3 import BonusSchedule, OpCostMetrics, OpCostPolicy, OpCostPPO

ENV_ID = "OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0"

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=150_000)
parser.add_argument("--lam", type=float, default=0.015)
args = parser.parse_args()

env = make_vec_env(ENV_ID, n_envs=16, seed=0)
model = OpCostPPO(OpCostPolicy, env, n_steps=64, batch_size=512, learning_rate=5e-4, seed=0)
schedule = BonusSchedule(lam=args.lam, after_success=0.8)
model.learn(args.steps, callback=[schedule, OpCostMetrics()], progress_bar=True)

eval_env = gym.make(ENV_ID)
successes, rates = [], []
for episode in range(20):
    *_, (_, _, info) = episode_steps(model, eval_env, seed=1000 + episode)
    successes.append(info["is_success"])
    rates.append(info["opcost_episode"]["prediction_rate"])
print(f"success {np.mean(successes):.2f}, prediction rate {np.mean(rates):.2f}")
