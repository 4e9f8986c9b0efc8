"""ViZDoom defend_the_center on seeds: the lam = 0 base agents (learning curves, kills), and the
trade-offs forked from them against the random gate at the same rate.

Each seed trains ``OpCost-Vizdoom-DefendCenter-v1`` (the gate held at observe, 8 envs, ``n_steps``
128, batch 256, learning rate 2.5e-4; ``results/vizdoom_seeds/base/lam0_seed<S>``), and with the
speed levers of ``benchmarks/vizdoom_speed.py``: a grey screen and 16 envs of ``n_steps`` 64 in
subprocesses, at 60x80 (``base_grey60x80_4epochs``; with the Nature CNN's widths halved,
``--pixel-channels '[16, 32, 32]'``, ``base_grey60x80_narrow``, and at three quarters,
``base_grey60x80_24_48_48``, and that in bfloat16, ``--pixel-dtype bfloat16``,
``base_grey60x80_24_48_48_bf16``; and in float32 on a second machine, an AVX2 CPU, after the grey
CNN moved to channels-last memory, ``base_grey60x80_24_48_48_channels_last``, and there with 3 epochs,
``base_grey60x80_24_48_48_3epochs``, 3 epochs at a learning rate of 3.33e-4,
``base_grey60x80_24_48_48_3epochs_lr``, and 2 epochs at 5e-4, ``base_grey60x80_24_48_48_2epochs_lr``)
and at 30x40
(``base_fast_4epochs``), each also with 2 epochs instead of 4 (``base_grey60x80``, ``base_fast``).
The figure has a panel per group of bases, today's settings in grey on each, with the rolling mean
over 100 episodes of the return plus one against env steps and frames (4 a step): the kills of an
episode where it ends in the agent's death, as every episode here does once it lasts less than the
game's 2100 tics. The
table adds, for each evaluated seed, the kills an episode (its positive rewards) over the
evaluation's episodes, from its traces (not committed: ``opcost eval RUN --episodes 20`` writes
them again, and evaluation of a saved model gives the same episodes on any machine). The forks
(``results/vizdoom_seeds/forks/<objective>/seed<S>``, 100k steps; ``forks_300k``, 300k; and
``forks_grey60x80_24_48_48_bf16``, 100k steps from the bfloat16 bases, on their settings) are
tabulated by their kills as a share of those of the base each was forked from, their prediction rate and the energy they
save, over seeds, with the env steps, frames and minutes each seed trained.

    python benchmarks/reproduce/vizdoom_seeds.py
"""

from __future__ import annotations

import argparse
import csv
import textwrap
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import FuncFormatter  # noqa: E402

from opcost_gym.experiment import RunFolder, read_traces  # noqa: E402
from opcost_gym.experiment.seeds import interval_text, over_seeds  # noqa: E402
from seeds_table import energy_saved, last_logged  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "benchmarks" / "results" / "vizdoom_seeds"
BASES = {"base": "today's settings", "base_grey60x80_4epochs": "grey 60x80, 16 envs, subprocesses",
         "base_grey60x80_narrow": "grey 60x80, 16 envs, subprocesses, CNN 16-32-32",
         "base_grey60x80_24_48_48": "grey 60x80, 16 envs, subprocesses, CNN 24-48-48",
         "base_grey60x80_24_48_48_bf16": "grey 60x80, 16 envs, subprocesses, CNN 24-48-48 in bfloat16",
         "base_grey60x80_24_48_48_channels_last":
             "grey 60x80, 16 envs, subprocesses, CNN 24-48-48 channels-last (second machine)",
         "base_grey60x80_24_48_48_3epochs": "grey 60x80, 16 envs, subprocesses, CNN 24-48-48, 3 epochs (second machine)",
         "base_grey60x80_24_48_48_3epochs_lr":
             "grey 60x80, 16 envs, subprocesses, CNN 24-48-48, 3 epochs, learning rate 3.33e-4 (second machine)",
         "base_grey60x80_24_48_48_2epochs_lr":
             "grey 60x80, 16 envs, subprocesses, CNN 24-48-48, 2 epochs, learning rate 5e-4 (second machine)",
         "base_grey60x80": "grey 60x80, 2 epochs, 16 envs, subprocesses",
         "base_fast_4epochs": "grey 30x40, 16 envs, subprocesses",
         "base_fast": "grey 30x40, 2 epochs, 16 envs, subprocesses"}
FIRST_KILLS = 10  # the base table gives the step at which the rolling kills first reach this
FRAME_SKIP = 4


def curve(run: Path) -> tuple[list[float], list[float]]:
    rows = []
    for path in RunFolder(run).progress_files():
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


def fork_table(forks: Path) -> list[str]:
    """A row per objective; each fork's kills as a share of those of the base it was forked from."""
    lines = ["| objective | seeds | kills, share of the base's: mean [95% CI] · lowest | prediction rate: the same | "
             "energy saved: the same | per seed (kills @ prediction, base kills) | final λ, per seed | env steps (frames) | "
             "train min per seed |", "|---|---|---|---|---|---|---|---|---|"]
    for group in sorted(path for path in forks.glob("*") if path.is_dir()):
        runs = [run for run in sorted(group.glob("seed*")) if RunFolder(run).traces_file.is_file()]
        if not runs:
            continue
        configs = [RunFolder(run).read_config() for run in runs]
        reports = [RunFolder(run).read_eval() for run in runs]
        seeds = [config.seed for config in configs]
        fork_kills = [mean_kills(run) for run in runs]
        base_kills = [mean_kills(REPO / config.fork_from) for config in configs]
        shares = [k / b for k, b in zip(fork_kills, base_kills)]
        rates = [report["prediction_rate"]["mean"] for report in reports]
        saved = [energy_saved(report, config.k) for report, config in zip(reports, configs)]
        steps = configs[0].steps
        minutes = sum(RunFolder(run).read_summary()["train_seconds"] for run in runs) / 60 / len(runs)
        lams = [last_logged(run, "opcost/lam") for run in runs]
        per_seed = ", ".join(f"{seed}: {k:.2f} @ {r:.2f} ({b:.2f})" for seed, k, r, b in zip(seeds, fork_kills, rates, base_kills))
        lines.append(f"| {group.name} | {len(runs)} | {stats(shares)} | {stats(rates)} | {stats(saved)} | {per_seed} | "
                     f"{', '.join(f'{lam:.3f}' for lam in lams)} | {steps / 1000:.0f}k ({steps * FRAME_SKIP / 1e6:.1f}M) | "
                     f"{minutes:.0f} |")
    return lines


def main() -> None:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    runs = {name: sorted(path.parent for path in (RESULTS / name).glob("lam0_seed*/config.json")) for name in BASES}
    reference = "base"
    columns = 4
    rows = -(-len(BASES) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4 * columns, 3.5 * rows), sharex=True, sharey=True)
    for ax, (name, settings) in zip(axes.flat, BASES.items()):
        if name != reference:  # today's settings, in grey on every other panel
            for run in runs[reference]:
                ax.plot(*curve(run), color="0.8", linewidth=1)
        for run, colour in zip(runs[name], ("C0", "C1", "C2")):
            ax.plot(*curve(run), color=colour, linewidth=1.2, label=run.name)
        ax.set_title(textwrap.fill(settings, 48), fontsize=8)
        ax.grid(alpha=0.3)
        frames = ax.secondary_xaxis("top", functions=(lambda x: x * FRAME_SKIP, lambda x: x / FRAME_SKIP))
        frames.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1e6:g}M"))
        frames.tick_params(labelsize=6)
        ax.tick_params(labelsize=7)
    for ax in axes.flat[len(BASES):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("env steps (top: frames)", fontsize=8)
    for ax in axes[:, 0]:
        ax.set_ylabel("kills an episode\n(return + 1, rolling 100)", fontsize=8)
    axes.flat[0].legend(loc="lower right", fontsize=7, title="seed; grey elsewhere: these", title_fontsize=7)
    fig.suptitle("ViZDoom defend_the_center, lam = 0, the gate held at observe", fontsize=10)
    fig.tight_layout()
    figure = RESULTS / "base_learning_curves.png"
    fig.savefig(figure, dpi=100)
    print(f"wrote {figure}")
    print(f"| settings | seed | env steps | frames | last rolling return + 1 | rolling {FIRST_KILLS} kills first at | "
          "evaluation: episodes, kills an episode (range) | train min |")
    print("|---|---|---|---|---|---|---|---|")
    for name, run in ((name, run) for name in BASES for base in runs[name]
                      for run in [*sorted(base.glob("finished_at_*")), base]):
        folder = RunFolder(run)
        logged_steps, logged_kills = curve(run)  # none in a finished_at_* folder: its logs stay with the run
        steps = folder.read_summary()["num_timesteps"] if folder.summary_file.is_file() else logged_steps[-1]
        rolling = f"{logged_kills[-1]:.2f}" if logged_kills else ""
        reached = [step for step, value in zip(logged_steps, logged_kills) if value >= FIRST_KILLS]
        cells = [BASES[name], str(run.relative_to(RESULTS / name)), f"{steps / 1000:.0f}k", f"{steps * FRAME_SKIP / 1e6:.2f}M",
                 rolling, f"{reached[0] / 1000:.0f}k" if reached else ("never" if logged_kills else "")]
        if folder.traces_file.is_file():
            episode_kills = kills(run)
            cells.append(f"{len(episode_kills)}, {sum(episode_kills) / len(episode_kills):.2f} "
                         f"({min(episode_kills):.0f} to {max(episode_kills):.0f})")
        else:
            cells.append("no traces" if folder.eval_file.is_file() else "not evaluated")
        cells.append(f"{folder.read_summary()['train_seconds'] / 60:.0f}" if folder.summary_file.is_file() else "")
        print("| " + " | ".join(cells) + " |")
    print()
    for name, settings in BASES.items():
        evaluated = [run for run in runs[name] if RunFolder(run).traces_file.is_file()]
        if evaluated:
            minutes = [RunFolder(run).read_summary()["train_seconds"] / 60 for run in evaluated]
            steps = RunFolder(evaluated[0]).read_summary()["num_timesteps"]
            print(f"{settings}, {steps / 1000:.0f}k steps: kills an episode over {len(evaluated)} seeds "
                  f"{stats([mean_kills(run) for run in evaluated])} "
                  f"(mean [95% CI] · lowest), {sum(minutes) / len(minutes):.0f} train min per seed")
    for forks in sorted(RESULTS.glob("forks*")):
        print(f"\n{forks.name}:")
        print("\n".join(fork_table(forks)))


if __name__ == "__main__":
    main()
