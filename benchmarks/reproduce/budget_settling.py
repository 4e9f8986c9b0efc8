"""Whether each budget run's prediction rate settled at its target: per seed, the rollouts' prediction
rate over the last quarter of training (mean and range), its distance from ``target_prediction``,
and the evaluation's success and rate.

    python benchmarks/reproduce/budget_settling.py benchmarks/results/dynamic_obstacles_seeds/forks_predloss/charge_target0.5 ...

Each argument is a folder of seed runs (``seed<N>/``). A run settles where the mean over that quarter
is within 0.05 of the target; it collapses where its evaluation predicts more than the target plus
0.2.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from opcost_gym.experiment import RunFolder

SETTLED_WITHIN = 0.05
COLLAPSE_ABOVE = 0.2


def rollout_rates(run: Path) -> tuple[np.ndarray, np.ndarray]:
    steps, rates = [], []
    for path in RunFolder(run).progress_files():
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                if row.get("opcost/prediction_rate"):
                    steps.append(float(row["time/total_timesteps"]))
                    rates.append(float(row["opcost/prediction_rate"]))
    order = np.argsort(steps)
    return np.asarray(steps)[order], np.asarray(rates)[order]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("settings", nargs="+", type=Path, help="folders of seed runs")
    args = parser.parse_args()
    print("| setting | seed | target | settled rate (last quarter) | range | off target | eval rate | success | verdict |")
    print("|---|---|---|---|---|---|---|---|---|")
    for setting in args.settings:
        for run in sorted(setting.glob("seed*"), key=lambda p: int(p.name.removeprefix("seed"))):
            folder = RunFolder(run)
            if not folder.eval_file.is_file():
                print(f"| {setting.name} | {run.name.removeprefix('seed')} | not evaluated yet |")
                continue
            target = folder.read_config().target_prediction
            steps, rates = rollout_rates(run)
            last = rates[steps >= steps[-1] * 0.75]
            report = folder.read_eval()
            off = abs(float(last.mean()) - target)
            verdict = ("collapsed" if report["prediction_rate"]["mean"] > target + COLLAPSE_ABOVE
                       else "settled" if off <= SETTLED_WITHIN else "off target")
            print(f"| {setting.name} | {run.name.removeprefix('seed')} | {target:g} | {last.mean():.3f} | "
                  f"{last.min():.2f} to {last.max():.2f} | {off:.3f} | {report['prediction_rate']['mean']:.3f} | "
                  f"{report['success']['mean']:.2f} | {verdict} |")


if __name__ == "__main__":
    main()
