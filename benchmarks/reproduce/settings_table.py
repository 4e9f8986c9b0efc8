"""One row per setting (a folder of evaluated seed runs, ``seed<N>/``): prediction rate and success over
its seeds, the worst seed, steps an episode, energy per successful episode, and each seed's success.

    python benchmarks/reproduce/settings_table.py benchmarks/results/dynamic_obstacles_seeds/forks_predloss/charge_target0.5 ...

A seed not evaluated yet is left out, and the row says how many seeds it has.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from opcost_gym.experiment import RunFolder
from opcost_gym.experiment.frontier import energy_per_success
from opcost_gym.experiment.seeds import interval_text, over_seeds


def row(setting: Path) -> str:
    runs = sorted((p for p in setting.glob("seed*") if RunFolder(p).eval_file.is_file()),
                  key=lambda p: int(p.name.removeprefix("seed")))
    if not runs:
        return f"| {setting.parent.name}/{setting.name} | 0 | | | | | |"
    reports = [RunFolder(run).read_eval() for run in runs]
    rate = over_seeds([r["prediction_rate"]["mean"] for r in reports])
    success = over_seeds([r["success"]["mean"] for r in reports])
    steps = np.mean([r["steps"]["mean"] for r in reports])
    energies = [energy_per_success(r) for r in reports]
    energy = "n/a" if None in energies else f"{np.mean(energies):.1f}"
    per_seed = ", ".join(f"{run.name.removeprefix('seed')}: {r['success']['mean']:.2f}" for run, r in zip(runs, reports))
    return (f"| {setting.parent.name}/{setting.name} | {len(runs)} | {rate['mean']:.2f} | "
            f"{success['mean']:.2f} [{interval_text(success)}] · {success['min']:.2f} to {success['max']:.2f} | "
            f"{steps:.1f} | {energy} | {per_seed} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("settings", nargs="+", type=Path, help="folders of seed runs")
    args = parser.parse_args()
    print("| setting | seeds | prediction rate | success [95% interval] · worst to best | steps an episode | "
          "energy per success | per seed |")
    print("|---|---|---|---|---|---|---|")
    for setting in args.settings:
        print(row(setting))


if __name__ == "__main__":
    main()
