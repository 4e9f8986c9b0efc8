"""Tabulates the Dynamic-Obstacles runs on seeds (``benchmarks/results/dynamic_obstacles_seeds/``):
the lam = 0 base runs of each recipe, and the forks of each seed's base with each objective; and the
random time costs (``benchmarks/results/dynamic_obstacles_random_delay/``); and the MultiRoom bases and
forks (``benchmarks/results/multiroom_seeds/``). Prints markdown: a row
per recipe or objective, over seeds: the mean with its 95% bootstrap interval, the interquartile
mean, the worst and best seed (``opcost_gym.experiment.seeds``). ``--figures`` also draws each tuned
objective's learning curves (lam among them) over its seeds, the frontier of each method, and the
performance profile of the learned and the random gate.

    python benchmarks/reproduce/seeds_table.py [--figures]
"""

from __future__ import annotations

import argparse
import csv
import re
from pathlib import Path

import numpy as np

from opcost_gym.experiment import RunError, RunFolder, learning_curves
from opcost_gym.experiment.plots import frontier, performance_profile
from opcost_gym.experiment.seeds import interval_text, over_seeds

RESULTS = Path(__file__).resolve().parents[1] / "results"
SEEDS = RESULTS / "dynamic_obstacles_seeds"
RANDOM_DELAY = RESULTS / "dynamic_obstacles_random_delay"
MULTIROOM = RESULTS / "multiroom_seeds"
MULTIROOM_BASES = ("n4s5_base_450k", "n6s6_base", "n6s6_free_gate_1200k", "n6_free_gate")
MULTIROOM_FORKS = ("n4s5_forks", "n6s6_forks", "n6_forks")
BASES = ("free_gate", "hold_gate", "base_held", "base_held_predloss", "base_sequence_minibatches", "base_segments")
FORKS = ("forks_predloss", "forks_held")


def last_logged(run: Path, key: str) -> float | None:
    """The last value of ``key`` in the run's progress files (a resumed run's last one last)."""
    values = []
    for path in RunFolder(run).progress_files():
        with open(path, newline="") as file:
            values += [row[key] for row in csv.DictReader(file) if row.get(key)]
    return float(values[-1]) if values else None


def energy_saved(report: dict, k: float) -> float:
    """One minus the energy an evaluation spent per step over an always-observe agent's (``k`` a step)."""
    episodes = report["per_episode"]
    return 1 - sum(e["energy"] for e in episodes) / sum(e["steps"] for e in episodes) / k


def seed_rows(group: Path) -> list[dict]:
    rows = []
    for run in sorted(path.parent for path in group.glob("*/config.json")):
        folder = RunFolder(run)
        config = folder.read_config()
        try:
            report = folder.read_eval()
        except RunError:
            continue
        summary = folder.read_summary()
        rows.append({
            "seed": config.seed,
            "steps": config.steps,
            "target": config.target_prediction,
            "solved_at": summary["bonus_switched_at"],
            "stages_passed_at": summary.get("stages_passed_at", []),
            "stages": len(config.curriculum),
            "minutes": summary["train_seconds"] / 60,
            "success": report["success"]["mean"],
            "prediction": report["prediction_rate"]["mean"],
            "energy_saved": energy_saved(report, config.k),
            "lam": last_logged(run, "opcost/lam"),
        })
    return rows


def seed_stats(values: list[float]) -> str:
    """``mean [low, high] · IQM · worst to best`` over seeds."""
    stats = over_seeds(values)
    return f"{stats['mean']:.2f} [{interval_text(stats)}] · {stats['iqm']:.2f} · {stats['min']:.2f} to {stats['max']:.2f}"


def base_table(groups: dict[str, Path], stages: bool = False) -> list[str]:
    """A row per recipe of ``lam = 0`` runs; with ``stages``, the steps at which each seed passed each
    curriculum stage ("-" for a stage not passed)."""
    stage_header = "curriculum stages passed at, per seed | " if stages else ""
    lines = ["| recipe | solved (rolling success 0.9 within the run's steps) | " + stage_header + "solved at, per seed | "
             "success: mean [95% CI] · IQM · worst to best | prediction rate | train min per seed |",
             "|---|---|---|---|---|---|" + ("---|" if stages else "")]
    for group, folder in groups.items():
        rows = seed_rows(folder)
        if not rows:
            continue
        solved = sum(row["solved_at"] is not None for row in rows)
        steps = ", ".join("never" if row["solved_at"] is None else f"{row['solved_at'] / 1000:.0f}k" for row in rows)
        success = [row["success"] for row in rows]
        passed = "; ".join(", ".join([f"{at / 1000:.0f}k" for at in row["stages_passed_at"]]
                                     + ["-"] * (row["stages"] - len(row["stages_passed_at"]))) for row in rows)
        budgets = [f"{row['steps'] / 1000:.0f}k" for row in rows]
        budgets = budgets[0] if len(set(budgets)) == 1 else ", ".join(budgets)  # per seed where they differ
        lines.append(f"| {group} | **{solved} of {len(rows)}** by {budgets} | "
                     + (f"{passed} | " if stages else "") + f"{steps} | {seed_stats(success)} | "
                     f"{np.mean([row['prediction'] for row in rows]):.2f} | {np.mean([row['minutes'] for row in rows]):.1f} |")
    return lines


def fork_table(groups: dict[str, Path]) -> list[str]:
    lines = ["| objective | seeds | success: mean [95% CI] · IQM · worst to best | prediction rate: the same | "
             "within 0.03 of the target | energy saved | per seed (success @ prediction) | final λ, per seed | "
             "train min per seed |", "|---|---|---|---|---|---|---|---|---|"]
    for name, group in groups.items():
        rows = seed_rows(group)
        if not rows:
            continue
        success = [row["success"] for row in rows]
        prediction = [row["prediction"] for row in rows]
        target = rows[0]["target"]
        within = "" if target is None else f"{sum(abs(p - target) <= 0.03 for p in prediction)} of {len(rows)}"
        per_seed = ", ".join(f"{row['seed']}: {row['success']:.2f} @ {row['prediction']:.2f}" for row in rows)
        lams = ", ".join(f"{row['lam']:.3f}" for row in rows if row["lam"] is not None)
        saved = np.mean([row["energy_saved"] for row in rows])
        lines.append(f"| {name} | {len(rows)} | {seed_stats(success)} | {seed_stats(prediction)} | {within} | {saved:.2f} | "
                     f"{per_seed} | {lams} | {np.mean([row['minutes'] for row in rows]):.1f} |")
    return lines


def random_gate_table(forks: Path) -> list[str]:
    """The learned gate against the random gate forked from the same base at the rate it reached."""
    lines = ["| target | seeds | learned gate: success, mean [95% CI] · IQM · worst to best | random gate: the same | "
             "prediction, learned / random | learned minus random, per seed | learned better | "
             "train min per seed, random gate |", "|---|---|---|---|---|---|---|---|"]
    for random_group in sorted(forks.glob("random_gate_target*")):
        target = random_group.name.removeprefix("random_gate_target")
        learned = {row["seed"]: row for row in seed_rows(forks / f"charge_target{target}")}
        random = {row["seed"]: row for row in seed_rows(random_group)}
        seeds = sorted(set(learned) & set(random))
        if not seeds:
            continue
        ours, theirs = ([rows[seed]["success"] for seed in seeds] for rows in (learned, random))
        gaps = ", ".join(f"{seed}: {a - b:+.2f}" for seed, a, b in zip(seeds, ours, theirs))
        rates = (f"{np.mean([learned[seed]['prediction'] for seed in seeds]):.2f} / "
                 f"{np.mean([random[seed]['prediction'] for seed in seeds]):.2f}")
        lines.append(f"| {target} | {len(seeds)} | {seed_stats(ours)} | {seed_stats(theirs)} | {rates} | {gaps} | "
                     f"{sum(a > b for a, b in zip(ours, theirs))} of {len(seeds)} | "
                     f"{np.mean([random[seed]['minutes'] for seed in seeds]):.1f} |")
    return lines


def seed_runs(group: Path) -> list[Path]:
    return sorted(path.parent for path in group.glob("*/eval.json"))


def draw_figures(forks: str) -> None:
    figures = SEEDS / forks / "figures"
    figures.mkdir(exist_ok=True)
    for group in sorted((SEEDS / forks).glob("*")):
        if re.search(r"target|minsuccess", group.name):
            learning_curves(seed_runs(group), figures / f"{group.name}_learning_curves.png")
    if forks != "forks_predloss":
        return
    folder = SEEDS / forks
    methods = {
        "paper's bonus (λ 0.015, 0.02)": ["bonus_lam0.015", "bonus_lam0.02"],
        "charge, fixed λ (0.02, 0.05, 0.1)": ["charge_lam0.02", "charge_lam0.05", "charge_lam0.1"],
        "charge, target rate (0.25, 0.5, 0.75)": ["charge_target0.25", "charge_target0.5", "charge_target0.75"],
        "random gate at the target rates": ["random_gate_target0.25", "random_gate_target0.5", "random_gate_target0.75"],
    }
    frontier({name: [seed_runs(folder / group) for group in groups] for name, groups in methods.items()},
             figures / "frontier.png", title="Dynamic-Obstacles 8x8, forked from each seed's lam = 0 base")
    profiles = {f"{gate} {target}": seed_runs(folder / f"{prefix}{target}")
                for target in ("0.25", "0.5", "0.75")
                for gate, prefix in (("learned", "charge_target"), ("random", "random_gate_target"))}
    performance_profile(profiles, figures / "performance_profile.png",
                        title="success over seeds: learned gate against a random gate at the same rate",
                        linestyles={name: "--" for name in profiles if name.startswith("random")})


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--figures", action="store_true", help="draw the tuned objectives' learning curves")
    args = parser.parse_args()
    print("\n".join(base_table({group: SEEDS / group for group in BASES})))
    for forks in FORKS:
        groups = {path.name: path for path in sorted((SEEDS / forks).glob("*")) if not path.name.startswith("random_gate")}
        print(f"\n{forks}:\n" + "\n".join(fork_table(groups)))
        if args.figures:
            draw_figures(forks)
    print("\nthe learned gate against a random gate at its rate:\n" + "\n".join(random_gate_table(SEEDS / "forks_predloss")))
    settings = sorted(path for path in RANDOM_DELAY.glob("*") if path.is_dir())
    print("\nrandom time costs, lam = 0 bases:\n" + "\n".join(base_table({s.name: s / "base" for s in settings})))
    print("\nrandom time costs, target 0.5 forks:\n"
          + "\n".join(fork_table({s.name: s / "target0.5" for s in settings})))
    print("\nMultiRoom, lam = 0 bases:\n"
          + "\n".join(base_table({group: MULTIROOM / group for group in MULTIROOM_BASES}, stages=True)))
    for forks in MULTIROOM_FORKS:
        groups = {path.name: path for path in sorted((MULTIROOM / forks).glob("*")) if not path.name.startswith("random_gate")}
        print(f"\nMultiRoom {forks}:\n" + "\n".join(fork_table(groups)))
        print(f"\nMultiRoom {forks}, the learned gate against a random gate at its rate:\n"
              + "\n".join(random_gate_table(MULTIROOM / forks)))
