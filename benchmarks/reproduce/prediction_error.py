"""The predictor's error against the steps since the last observation: for each run, episodes are
played observing every step (the actor's actions sampled), and from every encoding the predictor is
rolled ``1`` to ``--horizon`` steps on the actions taken, as the predict pathway would; each
rolled latent is compared with the encoding of the same step (mean squared error over the latent,
and the actor's KL from the encoding's distribution).

    python benchmarks/reproduce/prediction_error.py RUN [RUN ...] [--episodes 50] [--horizon 8]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch as th

from opcost_gym.experiment import RunFolder, load_model, make_env
from opcost_gym.pathways import first_predicting
from opcost_gym.sb3.gates import realised_error


def errors_by_steps(run: Path, episodes: int, horizon: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    model = load_model(run)
    policy = model.policy
    env = make_env(RunFolder(run).read_config())
    predict = first_predicting(env.get_wrapper_attr("pathways"))
    dims = list(policy.action_space.nvec[1:])
    rng = np.random.default_rng(seed)
    latent_errors = [[] for _ in range(horizon)]
    kls = [[] for _ in range(horizon)]
    with th.inference_mode():
        for episode in range(episodes):
            obs, _ = env.reset(seed=seed + episode)
            observations, hidden, done = [policy.obs_to_tensor(obs)[0]], th.zeros(1, 1, policy.hidden_size), False
            encodings = []
            latent, hidden, _ = policy.unroll(observations[0], hidden, th.ones(1))
            encodings.append(latent)
            while not done:
                logits = th.split(policy.actor_net(latent), dims, dim=1)
                action = [rng.choice(n, p=th.softmax(l[0].double(), 0).numpy()) for n, l in zip(dims, logits)]
                obs, _, terminated, truncated, _ = env.step(np.array([0, *action]))
                done = terminated or truncated
                observations.append(policy.obs_to_tensor(obs)[0])
                latent, hidden, _ = policy.unroll(observations[-1], hidden, th.zeros(1))
                encodings.append(latent)
            for start in range(len(encodings) - 1):
                rolled = encodings[start].unsqueeze(0)
                for ahead in range(1, min(horizon, len(encodings) - 1 - start) + 1):
                    step_obs = observations[start + ahead]
                    masked = {**step_obs, "observed": th.zeros_like(step_obs["observed"]),
                              "op": th.full_like(step_obs["op"], predict)}
                    predicted, rolled, _ = policy.unroll(masked, rolled, th.zeros(1))
                    target = encodings[start + ahead]
                    latent_errors[ahead - 1].append(float(((predicted - target) ** 2).mean()))
                    kls[ahead - 1].append(float(realised_error(policy, target, predicted, "kl")[0]))
    env.close()
    return np.array([np.mean(e) for e in latent_errors]), np.array([np.mean(k) for k in kls])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--horizon", type=int, default=8)
    parser.add_argument("--seed", type=int, default=10_000)
    args = parser.parse_args()
    th.set_num_threads(1)
    header = " | ".join(str(j) for j in range(1, args.horizon + 1))
    print(f"| run | measure | {header} |")
    print("|---|---|" + "---|" * args.horizon)
    for run in args.runs:
        latent, kl = errors_by_steps(run, args.episodes, args.horizon, args.seed)
        name = f"{run.parent.name}/{run.name}"
        print(f"| {name} | latent MSE | " + " | ".join(f"{v:.4f}" for v in latent) + " |")
        print(f"| {name} | actor KL | " + " | ".join(f"{v:.3f}" for v in kl) + " |")


if __name__ == "__main__":
    main()
