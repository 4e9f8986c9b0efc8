"""Where one training's time goes: cProfile (or wall clocks) of ``learn`` after a warm-up, summed by part.

Every figure is cumulative seconds under the profiler, which inflates Python calls most (the envs'
steps more than torch's kernels), so read them as rough shares of the total. ``--timers`` puts wall
clocks around the main parts' calls instead, without the profiler.

    python benchmarks/profile_training.py                                   # Dynamic-Obstacles, the recipe's settings
    python benchmarks/profile_training.py --free-gate --timers              # the gate as train_throughput.py has it, wall clocks
    python benchmarks/profile_training.py --baseline --timers               # train_throughput.py's stock RecurrentPPO
    python benchmarks/profile_training.py --env OpCost-Vizdoom-DefendCenter-v1 --n-envs 8 --n-steps 128 --batch-size 256 --steps 4096
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

import torch as th
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.env_util import make_vec_env
from train_throughput import build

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


def timed_parts(model: RecurrentPPO, forward: str) -> dict[str, float]:
    """Wraps the main parts' methods in wall clocks (``forward``: the policy's rollout step); returns
    the seconds each adds up, by label."""
    seconds: dict[str, float] = {}
    for label, owner, name in (("rollouts (collect_rollouts)", model, "collect_rollouts"),
                               ("of which env steps (env.step)", model.env, "step"),
                               (f"of which rollout forward passes ({forward})", model.policy, forward),
                               ("PPO update (train)", model, "train")):
        seconds[label] = 0.0

        def timed(*args, _method=getattr(owner, name), _label=label, **kwargs):
            start = time.perf_counter()
            try:
                return _method(*args, **kwargs)
            finally:
                seconds[_label] += time.perf_counter() - start

        setattr(owner, name, timed)
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0")
    parser.add_argument("--n-envs", type=int, default=16)
    parser.add_argument("--n-steps", type=int, default=64)
    parser.add_argument("--batch-size", type=int, default=512)
    parser.add_argument("--steps", type=int, default=8192, help="env steps profiled, after one warm-up rollout")
    parser.add_argument("--free-gate", action="store_true",
                        help="the gate free from an even choice (as in train_throughput.py), not held at observe")
    parser.add_argument("--timers", action="store_true",
                        help="wall clocks around the main parts' calls instead of cProfile, which inflates Python")
    parser.add_argument("--baseline", action="store_true",
                        help="time train_throughput.py's stock RecurrentPPO instead (with --timers)")
    args = parser.parse_args()
    if args.baseline and not args.timers:
        parser.error("--baseline needs --timers: cProfile's parts are OpCostPPO's")
    th.set_num_threads(1)
    if args.baseline:
        settings = argparse.Namespace(n_envs=args.n_envs, n_steps=args.n_steps, batch_size=args.batch_size, epochs=4,
                                      hidden=128)
        model = build("baseline", args.env, settings)
    else:
        env = make_vec_env(args.env, n_envs=args.n_envs, seed=0)
        model = OpCostPPO(OpCostPolicy, env, n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=4, seed=0,
                          device="cpu", hold_gate=not args.free_gate)
    model.learn(args.n_envs * args.n_steps)
    subject = "stock RecurrentPPO" if args.baseline else "gate free" if args.free_gate else "gate held at observe"
    header = (f"env={args.env} n_envs={args.n_envs} n_steps={args.n_steps} batch={args.batch_size} epochs=4 "
              f"steps={args.steps} torch_threads=1 {subject}")
    if args.timers:
        seconds = timed_parts(model, "forward" if args.baseline else "forward_streams")
        start = time.perf_counter()
        model.learn(args.steps, reset_num_timesteps=False)
        wall = time.perf_counter() - start
        print(f"{header}, wall clocks")
        for label, part in seconds.items():
            print(f"{label:50s} {part:7.2f} s   {part / wall:4.0%}")
        print(f"{'all':50s} {wall:7.2f} s   ({args.steps / wall:.0f} steps/s)")
        return
    profile = cProfile.Profile()
    start = time.perf_counter()
    profile.enable()
    model.learn(args.steps, reset_num_timesteps=False)
    profile.disable()
    wall = time.perf_counter() - start
    stats = pstats.Stats(profile).stats
    print(header)
    for label, (suffix, name) in PARTS.items():
        seconds = sum(cumulative for (file, _, function), (_, _, _, cumulative, _) in stats.items()
                      if file.endswith(suffix) and function == name)
        print(f"{label:50s} {seconds:7.2f} s")
    print(f"{'all, under the profiler':50s} {wall:7.2f} s   ({args.steps / wall:.0f} steps/s)")


if __name__ == "__main__":
    main()
