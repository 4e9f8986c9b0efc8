"""Where one training's time goes: cProfile of ``OpCostPPO.learn`` after a warm-up, summed by part.

Every figure is cumulative seconds under the profiler (which inflates all parts alike), so read
them as shares of the total.

    python benchmarks/profile_training.py                                   # Dynamic-Obstacles, the recipe's settings
    python benchmarks/profile_training.py --env OpCost-Vizdoom-DefendCenter-v1 --n-envs 8 --n-steps 128 --batch-size 256 --steps 4096
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

import torch as th
from stable_baselines3.common.env_util import make_vec_env

import opcost_gym  # noqa: F401  (registers the ids)
from opcost_gym.sb3 import OpCostPolicy, OpCostPPO

PARTS = {  # label: (file suffix, function name)
    "env steps (DummyVecEnv, the wrapper, the env)": ("dummy_vec_env.py", "step_wait"),
    "rollouts (collect_rollouts)": ("ppo.py", "collect_rollouts"),
    "rollout forward passes (forward_streams)": ("policy.py", "forward_streams"),
    "PPO update (train)": ("ppo.py", "train"),
    "update forward (evaluate_streams)": ("policy.py", "evaluate_streams"),
    "update backward": ("~", "<method 'run_backward' of 'torch._C._EngineBase' objects>"),
    "building minibatches (buffer get)": ("ppo.py", "get"),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0")
    parser.add_argument("--n-envs", type=int, default=16)
    parser.add_argument("--n-steps", type=int, default=64)
    parser.add_argument("--batch-size", type=int, default=512)
    parser.add_argument("--steps", type=int, default=8192, help="env steps profiled, after one warm-up rollout")
    args = parser.parse_args()
    th.set_num_threads(1)
    env = make_vec_env(args.env, n_envs=args.n_envs, seed=0)
    model = OpCostPPO(OpCostPolicy, env, n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=4, seed=0,
                      device="cpu", hold_gate=True)
    model.learn(args.n_envs * args.n_steps)
    profile = cProfile.Profile()
    start = time.perf_counter()
    profile.enable()
    model.learn(args.steps, reset_num_timesteps=False)
    profile.disable()
    wall = time.perf_counter() - start
    stats = pstats.Stats(profile).stats
    print(f"env={args.env} n_envs={args.n_envs} n_steps={args.n_steps} batch={args.batch_size} epochs=4 "
          f"steps={args.steps} torch_threads=1 gate held at observe")
    for label, (suffix, name) in PARTS.items():
        seconds = sum(cumulative for (file, _, function), (_, _, _, cumulative, _) in stats.items()
                      if file.endswith(suffix) and function == name)
        print(f"{label:50s} {seconds:7.2f} s")
    print(f"{'all, under the profiler':50s} {wall:7.2f} s   ({args.steps / wall:.0f} steps/s)")


if __name__ == "__main__":
    main()
