"""One row per setting (a folder of evaluated seed runs, ``seed<N>/``): prediction rate and success over
its seeds, the worst seed, steps an episode, energy per successful episode, and each seed's success.

    python benchmarks/reproduce/settings_table.py benchmarks/results/dynamic_obstacles_seeds/forks_predloss/charge_target0.5 ...

A seed not evaluated yet is left out, and the row says how many seeds it has.
"""

from __future__ import annotations

import argparse
from pathlib import Path


from opcost_gym.experiment import RunFolder
from opcost_gym.experiment.frontier import over_seed_runs
from opcost_gym.experiment.seeds import interval_text


def row(setting: Path) -> str:
    runs = sorted((p for p in setting.glob("seed*") if RunFolder(p).eval_file.is_file()),
                  key=lambda p: int(p.name.removeprefix("seed")))
    if not runs:
        return f"| {setting.parent.name}/{setting.name} | 0 | | | | | |"
    summary = over_seed_runs(runs)
    success = summary["success"]
    energy = "n/a" if summary["energy_per_success"] is None else f"{summary['energy_per_success']:.1f}"
    per_seed = ", ".join(f"{run.name.removeprefix('seed')}: {value:.2f}"
                         for run, value in zip(runs, summary["per_seed"]))
    return (f"| {setting.parent.name}/{setting.name} | {len(runs)} | {summary['prediction_rate']['mean']:.2f} | "
            f"{success['mean']:.2f} [{interval_text(success)}] · {success['min']:.2f} to {success['max']:.2f} | "
            f"{summary['steps']:.1f} | {energy} | {per_seed} |")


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
