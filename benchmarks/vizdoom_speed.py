"""Pixel training speed on ViZDoom: each lever of issue 13 alone, then together, against today's settings.

Every setting trains ``OpCostPPO`` (gate held at observe, so the encoder runs on every row) for
``--steps`` env steps after a warm-up rollout; the settings take turns, ``--rounds`` times, in this
one process, and each prints its median steps/s and its ratio to today's settings.

    python benchmarks/vizdoom_speed.py --rounds 2 --steps 4096
    python benchmarks/vizdoom_speed.py --only "grey, 16 envs, subprocesses"   # one setting beside today's
    python benchmarks/vizdoom_speed.py --baseline-rev 98d4cc5 180e515 --only ...   # and today's on older code

``--baseline-rev`` also times today's settings on the code of each git revision it names, checked out
into a temporary worktree and run in a subprocess in its turn of every round, and adds a column of
ratios to each: a code change and the settings measured in one run. The old code's gate is held at
observe by ``RandomGate`` at a predict probability of 0 (its gate head still trains), so any revision
since the first reproduction runs, ``98d4cc5`` (the code when issue 13 was filed) included.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import opcost_gym  # noqa: F401  (registers the ids)
from opcost_gym.sb3 import OpCostPolicy, OpCostPPO
from opcost_gym.sb3.torch_layers import NATURE_CHANNELS

ENV_ID = "OpCost-Vizdoom-DefendCenter-v1"
TODAY = {"n_envs": 8, "n_steps": 128, "batch_size": 256, "n_epochs": 4, "grey": False, "downscale": 2,
         "subprocess": False, "threads": 1, "pixel_channels": NATURE_CHANNELS,
         "pixel_dtype": "float32"}
NARROW = (16, 32, 32)
THREE_QUARTERS = (24, 48, 48)
GREY_SET = {"grey": True, "n_envs": 16, "n_steps": 64, "subprocess": True}  # the levers that keep the learning
SETTINGS = {
    "today (8 envs, n_steps 128, batch 256, 4 epochs, colour)": {},
    "grey": {"grey": True},
    "30x40 (the small CNN)": {"downscale": 4},
    "2 epochs": {"n_epochs": 2},
    "batch 1024": {"batch_size": 1024},
    "16 envs, n_steps 64": {"n_envs": 16, "n_steps": 64},
    "CNN 16-32-32 (the Nature CNN's widths halved)": {"pixel_channels": NARROW},
    "envs in subprocesses": {"subprocess": True},
    "envs in subprocesses, 2 torch threads": {"subprocess": True, "threads": 2},
    "grey, 16 envs, subprocesses": GREY_SET,
    "grey, 16 envs, subprocesses, CNN 16-32-32": {**GREY_SET, "pixel_channels": NARROW},
    "grey, 16 envs, subprocesses, CNN 24-48-48": {**GREY_SET, "pixel_channels": THREE_QUARTERS},
    "CNN in bfloat16": {"pixel_dtype": "bfloat16"},
    "grey, 16 envs, subprocesses, CNN in bfloat16": {**GREY_SET, "pixel_dtype": "bfloat16"},
    "grey, 16 envs, subprocesses, CNN 24-48-48 in bfloat16":
        {**GREY_SET, "pixel_channels": THREE_QUARTERS, "pixel_dtype": "bfloat16"},
    "grey, 16 envs, subprocesses, CNN 24-48-48, 3 epochs": {**GREY_SET, "pixel_channels": THREE_QUARTERS, "n_epochs": 3},
    "grey, 16 envs, subprocesses, CNN 24-48-48, 2 epochs": {**GREY_SET, "pixel_channels": THREE_QUARTERS, "n_epochs": 2},
    "grey, 16 envs, subprocesses, CNN 24-48-48, batch 512":
        {**GREY_SET, "pixel_channels": THREE_QUARTERS, "batch_size": 512},
    "grey, 16 envs, subprocesses, CNN 24-48-48 in bfloat16, batch 512":
        {**GREY_SET, "pixel_channels": THREE_QUARTERS, "pixel_dtype": "bfloat16", "batch_size": 512},
    "grey, 16 envs, subprocesses, 2 torch threads": {**GREY_SET, "threads": 2},
    "grey, 2 epochs, batch 1024, 16 envs, subprocesses": {**GREY_SET, "n_epochs": 2, "batch_size": 1024},
    "grey 30x40, 16 envs, subprocesses": {**GREY_SET, "downscale": 4},
    "grey 30x40, 2 epochs, 16 envs, subprocesses": {**GREY_SET, "downscale": 4, "n_epochs": 2},
}



def steps_per_second(setting: dict, steps: int) -> float:
    s = {**TODAY, **setting}
    th.set_num_threads(s["threads"])
    env = make_vec_env(ENV_ID, n_envs=s["n_envs"], seed=0, env_kwargs={"grey": s["grey"], "downscale": s["downscale"]},
                       vec_env_cls=SubprocVecEnv if s["subprocess"] else DummyVecEnv)
    model = OpCostPPO(OpCostPolicy, env, n_steps=s["n_steps"], batch_size=s["batch_size"], n_epochs=s["n_epochs"],
                      seed=0, device="cpu", hold_gate=True,
                      policy_kwargs=dict(encoder_kwargs={"pixel_channels": s["pixel_channels"],
                                                         "pixel_dtype": s["pixel_dtype"]}))
    model.learn(s["n_envs"] * s["n_steps"])
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    seconds = time.perf_counter() - start
    env.close()
    return (model.num_timesteps - s["n_envs"] * s["n_steps"]) / seconds


# run in the old worktree, with its opcost_gym: today's settings through the API every revision since the
# first reproduction has (the registered id, v0 before v1 existed; RandomGate, as hold_gate came later)
_OLD_CODE_RUN = """
import sys, time
import gymnasium as gym
import torch as th
from stable_baselines3.common.env_util import make_vec_env
import opcost_gym
from opcost_gym.sb3 import OpCostPolicy, OpCostPPO
assert opcost_gym.__file__.startswith(sys.argv[2]), opcost_gym.__file__
th.set_num_threads({threads})
env_id = next(name for name in ("{env_id}", "{env_id_v0}") if name in gym.registry)
env = make_vec_env(lambda: opcost_gym.RandomGate(gym.make(env_id), 0.0), n_envs={n_envs}, seed=0)
model = OpCostPPO(OpCostPolicy, env, n_steps={n_steps}, batch_size={batch_size}, n_epochs={n_epochs}, seed=0,
                  device="cpu")
model.learn({n_envs} * {n_steps})
start = time.perf_counter()
model.learn(int(sys.argv[1]), reset_num_timesteps=False)
seconds = time.perf_counter() - start
env.close()
print((model.num_timesteps - {n_envs} * {n_steps}) / seconds)
""".format(**TODAY, env_id=ENV_ID, env_id_v0=ENV_ID.replace("-v1", "-v0"))


@contextlib.contextmanager
def worktree(revision: str):
    """A temporary checkout of ``revision`` of this repository, removed afterwards."""
    repo = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as parent:
        path = str(Path(parent) / "code")
        subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", "--quiet", path, revision], check=True)
        try:
            yield path
        finally:
            subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", path], check=True)


def old_code_steps_per_second(path: str, steps: int) -> float:
    result = subprocess.run([sys.executable, "-c", _OLD_CODE_RUN, str(steps), path], cwd=path, check=True,
                            capture_output=True, text=True, env={**os.environ, "PYTHONPATH": path})
    return float(result.stdout.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=4096, help="env steps timed per setting and round")
    parser.add_argument("--only", nargs="+", metavar="SETTING",
                        help="time only these settings (by name, as printed), beside today's")
    parser.add_argument("--baseline-rev", nargs="+", default=[], metavar="REV",
                        help="also time today's settings on the code at each of these revisions")
    args = parser.parse_args()
    names = list(SETTINGS)
    if args.only:
        unknown = sorted(set(args.only) - set(names))
        if unknown:
            parser.error(f"unknown settings {unknown}; the settings are {names}")
        names = [names[0], *(name for name in names[1:] if name in args.only)]
    timers = {name: functools.partial(steps_per_second, SETTINGS[name], args.steps) for name in names}
    old_names = {revision: f"today's settings on the code of {revision}" for revision in args.baseline_rev}
    with contextlib.ExitStack() as stack:
        for revision, old_name in old_names.items():
            timers[old_name] = functools.partial(old_code_steps_per_second, stack.enter_context(worktree(revision)),
                                                 args.steps)
        medians = median_rates(timers, args.rounds)
    print(f"env={ENV_ID} rounds={args.rounds} steps={args.steps} gate held at observe")
    today = medians[names[0]]
    olds = [medians[old_name] for old_name in old_names.values()]
    print(f"{'setting':70s} {'steps/s':>8s} {'ratio':>6s}" + "".join(f" {'vs ' + revision:>12s}" for revision in old_names))
    for name, rate in medians.items():
        print(f"{name:70s} {rate:8.0f} {rate / today:6.2f}" + "".join(f" {rate / old:12.2f}" for old in olds))


def median_rates(timers: dict[str, Callable[[], float]], rounds: int) -> dict[str, float]:
    """Each timer's median steps/s over ``rounds``, the timers taking turns in every round."""
    rates: dict[str, list[float]] = {name: [] for name in timers}
    for _ in range(rounds):
        for name, timer in timers.items():
            rates[name].append(timer())
    return {name: statistics.median(values) for name, values in rates.items()}


if __name__ == "__main__":
    main()
