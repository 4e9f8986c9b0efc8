"""Training throughput: OpCostPPO + OpCostPolicy against stock RecurrentPPO with its LSTM policy.

Both train on the same env (Dynamic-Obstacles, then ViZDoom pixels) with the same ``n_envs``,
``n_steps``, batch, epochs and hidden size, in alternating rounds in one process, after an untimed
warm-up rollout and update of each. The ratio is the median of the rounds' ratios (each round times
both models back to back, so a slower spell of the machine falls on both); the rounds' lowest and
highest ratios follow it. The baseline's LSTM reads the same perception encoder
(``PerceptionEncoder``) as a features extractor, so the difference is the recurrence and the encoder
calls skipped on predicted steps. The OpCost agent's gate starts at an even choice, so about half
its steps predict; ``--bias-predict`` sets the gate's initial bias toward predicting, to see how
throughput grows with the prediction rate.

    python benchmarks/train_throughput.py --rounds 5 --steps 4096
    python benchmarks/train_throughput.py --n-envs 16 --n-steps 64 --batch-size 512   # the recipe's settings
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

import opcost_gym  # noqa: F401  (registers the ids)
from opcost_gym.sb3 import OpCostPolicy, OpCostPPO
from opcost_gym.sb3.torch_layers import PerceptionEncoder
from opcost_gym.wrappers import RESERVED_KEYS

ENV_IDS = ("OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0", "OpCost-Vizdoom-DefendCenter-v1")


class EncoderFeatures(BaseFeaturesExtractor):
    """The baseline's features: ``PerceptionEncoder`` on every perception key, beside the wrapper's
    ``observed``, ``op`` and ``prev_action`` flattened."""

    def __init__(self, observation_space: spaces.Dict, latent_dim: int = 128):
        self.extra_dim = sum(spaces.flatdim(observation_space[key]) for key in RESERVED_KEYS)
        super().__init__(observation_space, latent_dim + self.extra_dim)
        keys = [key for key in observation_space.spaces if key not in RESERVED_KEYS]
        self.encoder = PerceptionEncoder(observation_space, keys, latent_dim)

    def forward(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        extra = [obs[key].reshape(len(obs[key]), -1) for key in RESERVED_KEYS]
        return th.cat([self.encoder(obs, preprocessed=True), *extra], dim=1)


def build(kind: str, env_id: str, args) -> RecurrentPPO:
    env = make_vec_env(env_id, n_envs=args.n_envs, seed=0)
    common = dict(n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=args.epochs, seed=0, device="cpu")
    if kind == "opcost":
        model = OpCostPPO(OpCostPolicy, env, policy_kwargs=dict(hidden_size=args.hidden), **common)
        with th.no_grad():
            model.policy.gate_net[-1].bias.copy_(th.tensor([0.0, args.bias_predict]))
        return model
    policy_kwargs = dict(
        lstm_hidden_size=args.hidden,
        shared_lstm=True,
        enable_critic_lstm=False,
        features_extractor_class=EncoderFeatures,
        features_extractor_kwargs=dict(latent_dim=args.hidden),
        normalize_images=False,
    )
    return RecurrentPPO("MultiInputLstmPolicy", env, policy_kwargs=policy_kwargs, **common)


def timed_learn(model: RecurrentPPO, steps: int) -> float:
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def compare(env_id: str, args) -> None:
    """Prints both models' steps/s on ``env_id`` and their ratio."""
    print(
        f"env={env_id} rounds={args.rounds} steps/round={args.steps} n_envs={args.n_envs} n_steps={args.n_steps} "
        f"batch={args.batch_size} epochs={args.epochs} hidden={args.hidden} seed=0 torch_threads={th.get_num_threads()}"
    )
    start = time.perf_counter()
    th.manual_seed(0)
    models = {"opcost": build("opcost", env_id, args), "baseline": build("baseline", env_id, args)}
    for model in models.values():
        model.learn(args.n_envs * args.n_steps)  # a warm-up rollout and update, untimed
    rates: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(args.rounds):
        for name, model in models.items():
            if name == "opcost":
                model.policy.reset_counters()
            rates[name].append(timed_learn(model, args.steps))
    opcost, baseline = np.median(rates["opcost"]), np.median(rates["baseline"])
    ratios = [fast / slow for fast, slow in zip(rates["opcost"], rates["baseline"])]
    policy = models["opcost"].policy
    calls_per_step = policy.encoder_calls / max(policy.rows_seen, 1)
    for model in models.values():
        model.env.close()
    print(f"OpCostPPO + OpCostPolicy      {opcost:8.0f} steps/s")
    print(f"RecurrentPPO + LSTM policy    {baseline:8.0f} steps/s")
    print(f"ratio                         {np.median(ratios):8.3f}  (rounds {min(ratios):.3f} to {max(ratios):.3f})")
    print(f"encoder calls per step        {calls_per_step:8.3f}  (prediction rate {1 - calls_per_step:.3f}, last round)")
    print(f"wall time                     {time.perf_counter() - start:8.1f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=list(ENV_IDS), help="env ids, each compared in turn")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=4096, help="env steps per round and model")
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--n-steps", type=int, default=128)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--epochs", type=int, default=4)
    parser.add_argument("--hidden", type=int, default=128)
    parser.add_argument("--bias-predict", type=float, default=0.0, help="initial gate logit of predict over observe")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (more than 1 contends with the envs on 2 cores)")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    for env_id in args.envs:
        compare(env_id, args)


if __name__ == "__main__":
    main()
