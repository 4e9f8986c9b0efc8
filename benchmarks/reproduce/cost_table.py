"""What the agents pay, read from the committed runs' ``eval.json``: a row per setting (a folder of
seed runs), over seeds, with success (mean, worst seed), the prediction rate, ticks per episode and
per successful episode, and energy per successful episode in the report's units (observe ``k``,
predict 1) and in the policy's measured multiply-adds (``measured_energies``, in predictor steps),
each against the setting's reference (its base, trained as long); on ViZDoom, which has no success,
"success" is the return (kills less deaths) an episode and "a success" a unit of it. Then each seed's numbers.

    python benchmarks/reproduce/cost_table.py [EXPERIMENT ...]   # default: all of EXPERIMENTS
    python benchmarks/reproduce/cost_table.py --write            # all, into benchmarks/results/cost_tables.md
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from opcost_gym.experiment import RunFolder
from opcost_gym.experiment.config import measured_energies_of, own_energies
from opcost_gym.experiment.seeds import interval_text, over_seeds

RESULTS = Path(__file__).resolve().parents[1] / "results"
TABLES = RESULTS / "cost_tables.md"  # what docs/results.md shows; tests/test_committed_results.py rebuilds it
ASYNC = RESULTS / "dynamic_obstacles_async" / "steps1m"
SEEDS = RESULTS / "dynamic_obstacles_seeds"
# experiment: the reference setting first, then the settings beside it
EXPERIMENTS = {
    "async_free_first": [ASYNC / "bases", ASYNC / "free_first", ASYNC / "coin_first", ASYNC / "periodic_first"],
    "async_free_first_seeds10_14": [ASYNC.with_name("steps1m_seeds10_14") / "bases", ASYNC.with_name("steps1m_seeds10_14") / "free_first"],
    "async_free_fork": [ASYNC / "held_fork", ASYNC / "free_fork", ASYNC / "coin", ASYNC / "periodic"],
    "async_budgets": [ASYNC / "bases", ASYNC / "target0.5", ASYNC / "target0.5_300k", ASYNC / "target0.75"],
    "async_random_ticks": [RESULTS / "dynamic_obstacles_async" / "random_ticks_1m" / "scratch"],
    "floor_seeds0_4": [SEEDS / "base_held_predloss", SEEDS / "forks_predloss" / "penalty_minsuccess0.95_300k_anneal",
                       SEEDS / "forks_predloss" / "charge_target0.5_300k_anneal"],
    "floor_seeds10_14": [SEEDS / "base_held_predloss_seeds10_14",
                         SEEDS / "forks_predloss_seeds10_14" / "penalty_minsuccess0.95_300k_anneal",
                         SEEDS / "forks_predloss_seeds10_14" / "charge_target0.5_300k_anneal"],
    "readme_base": [SEEDS / "readme_base_seeds20_29"],
    "vizdoom_budget0.7": [RESULTS / "vizdoom_seeds" / "base", RESULTS / "vizdoom_seeds" / "forks_900k" / "charge_target0.7",
                          RESULTS / "vizdoom_seeds" / "forks_900k" / "random_gate_target0.7"],
}


def unit_energies(run: Path) -> dict[str, dict[str, float]]:
    """The run's pathway energies in the env's own units and in the policy's measured ones."""
    config = RunFolder(run).read_config()
    key = json.dumps([config.env_id, config.env_kwargs, config.k, config.asynchronous, config.hidden_size,
                      config.update_rule, config.pixel_channels, config.pixel_dtype, config.pathway_energies])
    if key not in _ENERGIES:
        _ENERGIES[key] = {"report": own_energies(config), "measured": measured_energies_of(config)}
    return _ENERGIES[key]


_ENERGIES: dict[str, dict[str, dict[str, float]]] = {}  # by what sets them: the env and the architecture


def seed_row(run: Path) -> dict[str, float | None]:
    """A seed's numbers; "a success" is a unit of return (a kill) where the env has no success flag."""
    episodes = RunFolder(run).read_eval()["per_episode"]
    flagged = all(e["success"] is not None for e in episodes)
    successes = sum(e["success"] if flagged else e["return_ext"] for e in episodes)
    successes = successes if successes > 0 else 0
    row = {"success": successes / len(episodes),
           "prediction_rate": sum(e["prediction_rate"] for e in episodes) / len(episodes),
           "ticks": sum(e["ticks"] for e in episodes) / len(episodes),
           "ticks_per_success": sum(e["ticks"] for e in episodes) / successes if successes else None}
    for unit, energies in unit_energies(run).items():
        spent = sum(n * energies[name] for e in episodes for name, n in e["op_counts"].items())
        row[f"{unit}_per_success"] = spent / successes if successes else None
    return row


def seed_runs(folder: Path) -> list[Path]:
    return sorted((p for p in folder.iterdir() if (p / "eval.json").is_file()), key=lambda p: int(p.name.split("seed")[-1]))


def table(settings: list[Path]) -> list[str]:
    rows = {folder: [seed_row(run) for run in seed_runs(folder)] for folder in settings if folder.is_dir()}
    rows = {folder: values for folder, values in rows.items() if values}  # a setting not yet evaluated is left out
    if not rows:
        return []
    reference = next(iter(rows.values()))
    keys = ("prediction_rate", "ticks", "ticks_per_success", "report_per_success", "measured_per_success")

    def mean(values, key):
        present = [v[key] for v in values if v[key] is not None]
        return sum(present) / len(present) if present else None

    lines = ["| setting | seeds | success [95% interval] · worst | prediction rate | ticks an episode | ticks a success "
             "| energy a success | measured compute a success |", "|---|---|---|---|---|---|---|---|"]
    for folder, values in rows.items():
        success = over_seeds([v["success"] for v in values])
        cells = [str(folder.relative_to(RESULTS)), str(len(values)),
                 f"{success['mean']:.2f} [{interval_text(success)}] · {success['min']:.2f}"]
        for key in keys:
            value, base = mean(values, key), mean(reference, key)
            against = f" ({value / base:.2f}x)" if value is not None and base and key != "prediction_rate" else ""
            cells.append("n/a" if value is None else f"{value:.{1 if key != 'prediction_rate' else 2}f}{against}")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| setting | per seed: success, prediction rate, ticks, energy and measured compute a success |",
              "|---|---|"]
    for folder, values in rows.items():
        per_seed = "; ".join(", ".join([f"{v['success']:.2f}", f"{v['prediction_rate']:.2f}"] + [
            "n/a" if v[key] is None else f"{v[key]:.1f}" for key in ("ticks_per_success", "report_per_success",
                                                                    "measured_per_success")]) for v in values)
        lines.append(f"| {folder.relative_to(RESULTS)} | {per_seed} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiments", nargs="*", help=f"among {list(EXPERIMENTS)} (default: all)")
    parser.add_argument("--write", action="store_true", help=f"write all of them to {TABLES.relative_to(RESULTS.parent)}")
    args = parser.parse_args()
    names = args.experiments or list(EXPERIMENTS)
    unknown = [name for name in names if name not in EXPERIMENTS]
    if unknown:
        parser.error(f"unknown experiments {unknown}: choose among {list(EXPERIMENTS)}")
    text = tables(names)
    if args.write:
        TABLES.write_text(text)
    print(text, end="")


def tables(names) -> str:
    """The markdown of each experiment's table, under a heading of its name."""
    built = {name: table(EXPERIMENTS[name]) for name in names}
    return "".join(f"### {name}\n\n" + "\n".join(lines) + "\n\n" for name, lines in built.items() if lines)


if __name__ == "__main__":
    main()
