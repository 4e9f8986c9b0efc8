"""The paper's analyses on the solved seeds, with each decision paired two ways: with the state it was
taken in (before the step) and with the state it observed or predicted (after the step).

* Dynamic-Obstacles (paper 3.2): the correlation of predicting with the distance to the nearest
  obstacle, on each seed's fork at each prediction budget and on the random gate at the same rate.
* MultiRoom N4-S5 (paper 3.6): the observe rate at or next to a door against inside a room.

Also the prediction rate both ways: the mean over episodes and the mean over steps (long episodes
weigh more); the observation at reset is always observed and is no decision, so it counts in
neither. Runs whose traces predate the state after the step are evaluated again first (the same
100 episodes, so ``eval.json`` keeps its values).

    python benchmarks/reproduce/seeds_analyses.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynamic_obstacles import obstacle_analysis
from multiroom import door_analysis
from opcost_gym.experiment import RunFolder, evaluate
from opcost_gym.experiment.seeds import interval_text, over_seeds

RESULTS = Path(__file__).resolve().parents[1] / "results"
DO_FORKS = RESULTS / "dynamic_obstacles_seeds" / "forks_predloss"
N4S5_FORKS = RESULTS / "multiroom_seeds" / "n4s5_forks"
GROUPS = [DO_FORKS / f"{gate}{target}" for target in ("0.25", "0.5", "0.75")
          for gate in ("charge_target", "random_gate_target")]
DOOR_GROUPS = [N4S5_FORKS / f"{gate}{target}" for target in ("0.5", "0.7") for gate in ("charge_target", "random_gate_target")]


def evaluated_runs(group: Path) -> list[Path]:
    """The group's seed runs, each with traces that hold the state after every step."""
    runs = sorted(path.parent for path in group.glob("*/eval.json"))
    for run in runs:
        folder = RunFolder(run)
        if not folder.traces_file.is_file() or "next_x" not in folder.traces_file.open().readline():
            report = folder.read_eval()
            evaluate(run, episodes=report["episodes"], seed=report["seed"], deterministic=report["deterministic"])
    return runs


def cell(values: list[float | None]) -> str:
    known = [v for v in values if v is not None]
    if not known:
        return "n/a"
    stats = over_seeds(known)
    return f"{stats['mean']:+.2f} [{interval_text(stats, '+.2f')}]"


def rates(runs: list[Path]) -> str:
    reports = [RunFolder(run).read_eval() for run in runs]
    episode = np.mean([report["prediction_rate"]["mean"] for report in reports])
    steps = np.mean([report["prediction_rate_by_steps"] for report in reports])
    return f"{episode:.2f} / {steps:.2f}"


def print_table(first: str, columns: list[str], groups: list[Path], analyse, cells) -> None:
    """A row per group with evaluated seeds: its name, seeds, both prediction rates, then ``cells`` of
    the seeds' ``analyse`` results."""
    header = [first, "seeds", "prediction rate: episode mean / step mean", *columns]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for group in groups:
        runs = evaluated_runs(group)
        if runs:
            print("| " + " | ".join([group.name, str(len(runs)), rates(runs), *cells([analyse(run) for run in runs])]) + " |")


def obstacle_cells(analyses: list[dict]) -> list[str]:
    decided = [a["decided_in"]["pearson_distance_vs_predict"] for a in analyses]
    perceived = [a["perceived"]["pearson_distance_vs_predict"] for a in analyses]
    per_seed = ", ".join(f"{d:+.2f} / {p:+.2f}" for d, p in zip(decided, perceived) if d is not None)
    return [cell(decided), cell(perceived), per_seed]


def door_cells(analyses: list[dict]) -> list[str]:
    columns = []
    for when in ("decided_in", "perceived"):
        doors = [a[when]["observe_rate_at_or_next_to_doors"] for a in analyses]
        rooms = [a[when]["observe_rate_inside_rooms"] for a in analyses]
        columns.append(f"{np.mean(doors):.2f} / {np.mean(rooms):.2f} (per seed: "
                       + ", ".join(f"{d:.2f} / {r:.2f}" for d, r in zip(doors, rooms)) + ")")
    return columns


def main() -> None:
    print_table("Dynamic-Obstacles fork", ["Pearson r, distance vs predicting: state decided in, mean [95% CI]",
                                           "the same: state perceived", "per seed (decided in / perceived)"],
                GROUPS, obstacle_analysis, obstacle_cells)
    print()
    print_table("MultiRoom N4-S5 fork", ["observe rate at or next to a door / inside rooms: state decided in",
                                         "the same: state perceived"], DOOR_GROUPS, door_analysis, door_cells)


if __name__ == "__main__":
    main()
