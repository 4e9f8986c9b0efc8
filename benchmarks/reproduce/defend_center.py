"""Paper section 3.3: ViZDoom defend_the_center from pixels.

Trains (one seed each) the two-stream agent with lam = 0 and with two lam > 0 switched on once the
mean return over 20 episodes reaches ``--bonus-after``, evaluates each on ``--episodes`` episodes with
fixed seeds, counts kills, and compares the mean observed frame with the mean predicted frame.

    python benchmarks/reproduce/defend_center.py --steps 60000 --bonus-after 1.0
"""

from __future__ import annotations

import argparse

import numpy as np

from _common import lam_experiments, run_experiments, write_analysis
from opcost_gym.experiment import RunFolder, TrainConfig, read_traces

ENV_ID = "OpCost-Vizdoom-DefendCenter-v0"
PAPER = "Fig. 3.7/3.8: prediction rate above 60% (73.8% over 4 episodes)"
SLUG = "vizdoom_defend_center"


def frame_analysis(run) -> dict:
    rows = read_traces(run)
    kills = {}
    for row in rows:
        kills[row["episode"]] = kills.get(row["episode"], 0.0) + max(row["reward_ext"], 0.0)
    data = np.load(RunFolder(run).frames_file)
    frames, observed = data["frames"].astype(float), data["observed"].astype(bool)
    analysis = {"kills_per_episode": float(np.mean(list(kills.values()))),
                "frames_observed": int(observed.sum()), "frames_predicted": int((~observed).sum())}
    if observed.any() and (~observed).any():
        analysis["mean_abs_difference_of_mean_frames"] = float(np.abs(frames[observed].mean(0) - frames[~observed].mean(0)).mean())
    return analysis


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--bonus-after", type=float, default=3.0, help="mean return that switches the bonus on")
    parser.add_argument("--lams", type=float, nargs=2, default=[0.002, 0.005])
    args = parser.parse_args()

    base = TrainConfig(ENV_ID, steps=args.steps, n_envs=8, n_steps=128, batch_size=256, bonus_after=args.bonus_after,
                       bonus_metric="return", bonus_window=20, checkpoint_every=20_000)
    experiments = lam_experiments(base, args.lams, PAPER)
    run_experiments(SLUG, experiments, args.episodes)
    write_analysis(SLUG, experiments, frame_analysis, "frame_analysis.json")


if __name__ == "__main__":
    main()
