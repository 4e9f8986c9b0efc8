"""Three pathways against two on ViZDoom defend_the_center: for each setting (a folder of evaluated
seed runs), the kills an episode, the share of steps each pathway ran and the energy an episode at
the glance preset's prices (``GLANCE_PATHWAYS``: observe 8, glance 2, predict 1), a two-pathway
run's observing and predicting steps repriced at those, so that both kinds compare.

    python benchmarks/reproduce/glance_table.py SETTING [SETTING ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from opcost_gym.envs.vizdoom import GLANCE_PATHWAYS
from opcost_gym.experiment import RunFolder
from opcost_gym.experiment.seeds import over_seeds

from vizdoom_seeds import kills  # noqa: E402  (the sibling script: kills from a run's traces)

PRICES = {pathway.name: pathway.energy_cost for pathway in GLANCE_PATHWAYS}


def seed_row(run: Path) -> dict[str, float]:
    episodes = RunFolder(run).read_eval()["per_episode"]
    counts = {name: sum(e["op_counts"].get(name, 0) for e in episodes) for name in PRICES}
    steps = sum(counts.values())
    return {"kills": float(np.mean(kills(run))),
            "energy": sum(PRICES[name] * n for name, n in counts.items()) / len(episodes),
            **{f"share_{name}": n / steps for name, n in counts.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("settings", nargs="+", type=Path)
    args = parser.parse_args()
    print("| setting | seeds | kills an episode: mean [95% CI] · lowest | observe | glance | predict | "
          "energy an episode at 8, 2, 1 | per seed (kills, energy) |")
    print("|---|---|---|---|---|---|---|---|")
    for setting in args.settings:
        runs = sorted(p for p in setting.glob("*seed*") if RunFolder(p).eval_file.is_file())  # forks' seedS, bases' lam0_seedS
        rows = [seed_row(run) for run in runs]
        summary = over_seeds([row["kills"] for row in rows])
        shares = [f"{np.mean([row[f'share_{name}'] for row in rows]):.2f}" for name in PRICES]
        per_seed = ", ".join(f"{row['kills']:.2f} / {row['energy']:.0f}" for row in rows)
        interval = "n/a" if summary["low"] is None else f"{summary['low']:.2f}, {summary['high']:.2f}"
        print(f"| {setting.relative_to(setting.parents[1])} | {len(rows)} | {summary['mean']:.2f} [{interval}] · "
              f"{summary['min']:.2f} | {' | '.join(shares)} | {np.mean([row['energy'] for row in rows]):.0f} | {per_seed} |")


if __name__ == "__main__":
    main()
