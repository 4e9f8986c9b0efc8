"""Tabulates the Dynamic-Obstacles runs on seeds (``benchmarks/results/dynamic_obstacles_seeds/``):
the lam = 0 base runs of each recipe, and the forks of each seed's base with each objective. Prints
markdown: a row per seed, then the mean and the worst seed.

    python benchmarks/reproduce/seeds_table.py
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from opcost_gym.experiment import RunError, RunFolder

SEEDS = Path(__file__).resolve().parents[1] / "results" / "dynamic_obstacles_seeds"


def last_logged(run: Path, key: str) -> float | None:
    """The last value of ``key`` in the run's ``progress.csv``."""
    with open(run / "progress.csv", newline="") as file:
        values = [row[key] for row in csv.DictReader(file) if row.get(key)]
    return float(values[-1]) if values else None


def seed_rows(group: Path) -> list[dict]:
    rows = []
    for run in sorted(path.parent for path in group.glob("*/config.json")):
        folder = RunFolder(run)
        config = folder.read_config()
        try:
            report = folder.read_eval()
        except RunError:
            continue
        rows.append({
            "seed": config.seed,
            "solved_at": folder.read_summary()["bonus_switched_at"],
            "success": report["success"]["mean"],
            "prediction": report["prediction_rate"]["mean"],
            "lam": last_logged(run, "opcost/lam"),
            "rolling": last_logged(run, "opcost/constraint"),
        })
    return rows


def base_table() -> list[str]:
    lines = ["| recipe | seed | solved at (rolling success 0.9) | success | prediction rate |", "|---|---|---|---|---|"]
    for group in ("free_gate", "hold_gate"):
        rows = seed_rows(SEEDS / group)
        for row in rows:
            solved = "never" if row["solved_at"] is None else f"{row['solved_at'] / 1000:.0f}k"
            lines.append(f"| {group} | {row['seed']} | {solved} | {row['success']:.2f} | {row['prediction']:.2f} |")
        if rows:
            solved = sum(row["solved_at"] is not None for row in rows)
            success = [row["success"] for row in rows]
            lines.append(f"| **{group}** | {len(rows)} seeds | **{solved} of {len(rows)}** | mean {np.mean(success):.2f}, "
                         f"worst {min(success):.2f} | mean {np.mean([row['prediction'] for row in rows]):.2f} |")
    return lines


def fork_table() -> list[str]:
    lines = ["| objective | seeds | success: mean (worst) | prediction rate: mean (lowest) | per seed (success @ prediction) | final λ |",
             "|---|---|---|---|---|---|"]
    for group in sorted((SEEDS / "forks").glob("*")):
        rows = seed_rows(group)
        if not rows:
            continue
        success = [row["success"] for row in rows]
        prediction = [row["prediction"] for row in rows]
        per_seed = ", ".join(f"{row['seed']}: {row['success']:.2f} @ {row['prediction']:.2f}" for row in rows)
        lams = ", ".join(f"{row['lam']:.3f}" for row in rows if row["lam"] is not None)
        lines.append(f"| {group.name} | {len(rows)} | {np.mean(success):.2f} ({min(success):.2f}) | "
                     f"{np.mean(prediction):.2f} ({min(prediction):.2f}) | {per_seed} | {lams} |")
    return lines


if __name__ == "__main__":
    print("\n".join(base_table()))
    print()
    print("\n".join(fork_table()))
