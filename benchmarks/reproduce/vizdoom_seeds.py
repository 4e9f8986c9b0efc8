"""ViZDoom defend_the_center on seeds: the lam = 0 base agents (learning curves, kills), and the
trade-offs forked from them against the random gate at the same rate.

Each seed trains ``OpCost-Vizdoom-DefendCenter-v1`` (the gate held at observe, 8 envs, ``n_steps``
128, batch 256, learning rate 2.5e-4; ``results/vizdoom_seeds/base/lam0_seed<S>``). The figure shows
the rolling mean over 100 episodes of the return plus one against env steps and frames (4 a step):
the kills of an episode where it ends in the agent's death, as every episode here does once it
lasts less than the game's 2100 tics. The table adds, for each evaluated seed, the kills an episode
(its positive rewards) over the evaluation's episodes, from its traces. The forks
(``results/vizdoom_seeds/forks/<objective>/seed<S>``) are tabulated by their kills as a share of
their seed's base, and their prediction rate, over seeds.

    python benchmarks/reproduce/vizdoom_seeds.py
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from opcost_gym.experiment import RunFolder, read_traces  # noqa: E402
from opcost_gym.experiment.seeds import interval_text, over_seeds  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "results" / "vizdoom_seeds"
FRAME_SKIP = 4


def curve(run: Path) -> tuple[list[float], list[float]]:
    rows = []
    for path in sorted(run.glob("progress*.csv")):
        with open(path, newline="") as file:
            rows += [row for row in csv.DictReader(file) if row.get("rollout/ep_rew_mean")]
    rows.sort(key=lambda row: float(row["time/total_timesteps"]))
    return ([float(row["time/total_timesteps"]) for row in rows], [float(row["rollout/ep_rew_mean"]) + 1 for row in rows])


def kills(run: Path) -> list[float]:
    per_episode: dict[int, float] = defaultdict(float)
    for row in read_traces(run):
        per_episode[row["episode"]] += max(row["reward_ext"], 0.0)
    return [per_episode[episode] for episode in sorted(per_episode)]


def mean_kills(run: Path) -> float:
    episode_kills = kills(run)
    return sum(episode_kills) / len(episode_kills)


def stats(values: list[float]) -> str:
    """``mean [95% CI] · lowest`` over seeds."""
    s = over_seeds(values)
    return f"{s['mean']:.2f} [{interval_text(s)}] · {s['min']:.2f}"


def fork_table() -> list[str]:
    base = {RunFolder(run).read_config().seed: mean_kills(run)
            for run in sorted((RESULTS / "base").glob("lam0_seed*")) if RunFolder(run).traces_file.is_file()}
    lines = ["| objective | seeds | kills, share of the base's: mean [95% CI] · lowest | prediction rate: the same | "
             "per seed (kills @ prediction, base kills) | final λ, per seed |", "|---|---|---|---|---|---|"]
    for group in sorted(path for path in (RESULTS / "forks").glob("*") if path.is_dir()):
        runs = [run for run in sorted(group.glob("seed*")) if RunFolder(run).traces_file.is_file()]
        if not runs:
            continue
        seeds = [RunFolder(run).read_config().seed for run in runs]
        fork_kills = [mean_kills(run) for run in runs]
        shares = [k / base[seed] for k, seed in zip(fork_kills, seeds)]
        rates = [RunFolder(run).read_eval()["prediction_rate"]["mean"] for run in runs]
        lams = []
        for run in runs:
            with open(run / "progress.csv", newline="") as file:
                lams.append([row["opcost/lam"] for row in csv.DictReader(file) if row.get("opcost/lam")][-1])
        per_seed = ", ".join(f"{seed}: {k:.2f} @ {r:.2f} ({base[seed]:.2f})" for seed, k, r in zip(seeds, fork_kills, rates))
        lines.append(f"| {group.name} | {len(runs)} | {stats(shares)} | {stats(rates)} | {per_seed} | "
                     f"{', '.join(f'{float(lam):.3f}' for lam in lams)} |")
    return lines


def main() -> None:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    runs = sorted(path.parent for path in (RESULTS / "base").glob("lam0_seed*/config.json"))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for run in runs:
        steps, values = curve(run)
        for ax, scale in zip(axes, (1, FRAME_SKIP)):
            ax.plot([s * scale for s in steps], values, label=run.name)
    for ax, label in zip(axes, ("env steps", "frames")):
        ax.set_xlabel(label)
        ax.set_ylabel("kills an episode (return + 1, rolling mean of 100)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("ViZDoom defend_the_center, lam = 0, the gate held at observe", fontsize=10)
    fig.tight_layout()
    figure = RESULTS / "base_learning_curves.png"
    fig.savefig(figure, dpi=100)
    print(f"wrote {figure}")
    print("| seed | env steps | frames | last rolling return + 1 | evaluation: episodes, kills an episode (range) | train min |")
    print("|---|---|---|---|---|---|")
    for run in runs:
        steps, values = curve(run)
        folder = RunFolder(run)
        cells = [run.name, f"{steps[-1] / 1000:.0f}k", f"{steps[-1] * FRAME_SKIP / 1e6:.2f}M", f"{values[-1]:.2f}"]
        if folder.traces_file.is_file():
            episode_kills = kills(run)
            cells.append(f"{len(episode_kills)}, {sum(episode_kills) / len(episode_kills):.2f} "
                         f"({min(episode_kills):.0f} to {max(episode_kills):.0f})")
        else:
            cells.append("not evaluated")
        cells.append(f"{folder.read_summary()['train_seconds'] / 60:.0f}" if folder.summary_file.is_file() else "")
        print("| " + " | ".join(cells) + " |")
    print()
    print("\n".join(fork_table()))


if __name__ == "__main__":
    main()
