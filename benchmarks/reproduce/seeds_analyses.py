"""The paper's analyses on the solved seeds, with each decision paired two ways: with the state it was
taken in (before the step) and with the state it observed or predicted (after the step).

* Dynamic-Obstacles (paper 3.2): the correlation of predicting with the distance to the nearest
  obstacle, on each seed's fork at each prediction budget and on the random gate at the same rate.
* MultiRoom N4-S5 (paper 3.6): the observe rate at or next to a door against inside a room.
* ViZDoom defend_the_center (paper 3.3): the prediction rate with a monster on screen against with
  none, and its correlation with the nearest monster's distance, on each seed's forks.

Also the prediction rate both ways: the mean over episodes and the mean over steps (long episodes
weigh more); the observation at reset is always observed and is no decision, so it counts in
neither. Runs whose traces predate the facts read here (the state after the step, the monsters on
screen) are evaluated again first (the same episodes, so ``eval.json`` keeps its values).

    python benchmarks/reproduce/seeds_analyses.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from opcost_gym.experiment import RunFolder, evaluate, read_traces
from opcost_gym.experiment.seeds import interval_text, over_seeds

RESULTS = Path(__file__).resolve().parents[1] / "results"
DO_FORKS = RESULTS / "dynamic_obstacles_seeds" / "forks_predloss"
N4S5_FORKS = RESULTS / "multiroom_seeds" / "n4s5_forks"
GROUPS = [DO_FORKS / f"{gate}{target}" for target in ("0.25", "0.5", "0.75")
          for gate in ("charge_target", "random_gate_target")]
DOOR_GROUPS = [N4S5_FORKS / f"{gate}{target}" for target in ("0.5", "0.7") for gate in ("charge_target", "random_gate_target")]
VIZDOOM_FORKS = RESULTS / "vizdoom_seeds" / "forks"
MONSTER_GROUPS = [VIZDOOM_FORKS / name for name in ("bonus_lam0.005", "charge_target0.5", "charge_target0.7",
                                                    "random_gate_target0.7", "charge_target0.85")]


def obstacle_analysis(run: Path) -> dict:
    """The correlation over steps of predicting with the distance to the nearest obstacle: in the
    state each decision was taken in (before the step), and in the state it observed or predicted
    (after the step)."""
    rows = read_traces(run)
    predicted = 1 - np.array([row["observed"] for row in rows])
    analysis = {}
    for when, key in (("decided_in", "obstacle_distance"), ("perceived", "next_obstacle_distance")):
        distance = np.array([row[key] for row in rows])
        analysis[when] = {"pearson_distance_vs_predict": correlation(distance, predicted)}
    return analysis


def door_analysis(run: Path) -> dict:
    """The observe rate at or next to doors (door distance <= 1) against inside rooms, both ways."""
    rows = read_traces(run)
    observed = np.array([row["observed"] for row in rows])
    analysis = {}
    for when, key in (("decided_in", "door_distance"), ("perceived", "next_door_distance")):
        near = np.array([row[key] <= 1 for row in rows])
        analysis[when] = {
            "observe_rate_at_or_next_to_doors": float(observed[near].mean()) if near.any() else None,
            "observe_rate_inside_rooms": float(observed[~near].mean()) if (~near).any() else None,
        }
    return analysis


def monster_analysis(run: Path) -> dict:
    """The prediction rate with a monster on screen and with none, and the correlation of predicting
    with the nearest monster's distance over the steps with one in view, both ways."""
    rows = read_traces(run)
    predicted = 1 - np.array([row["observed"] for row in rows])
    analysis = {}
    for when, prefix in (("decided_in", ""), ("perceived", "next_")):
        in_view = np.array([(row[f"{prefix}monsters_in_view"] or 0) > 0 for row in rows])
        distance = np.array([row[f"{prefix}monster_distance"] if seen else 0.0 for row, seen in zip(rows, in_view)])
        analysis[when] = {
            "share_in_view": float(in_view.mean()),
            "prediction_rate_in_view": float(predicted[in_view].mean()) if in_view.any() else None,
            "prediction_rate_none_in_view": float(predicted[~in_view].mean()) if (~in_view).any() else None,
            "pearson_distance_vs_predict": correlation(distance[in_view], predicted[in_view]),
        }
    return analysis


def correlation(x: np.ndarray, y: np.ndarray) -> float | None:
    return float(np.corrcoef(x, y)[0, 1]) if len(x) > 1 and x.std() > 0 and y.std() > 0 else None


def evaluated_runs(group: Path, column: str) -> list[Path]:
    """The group's seed runs, each with traces that hold ``column``."""
    runs = sorted(path.parent for path in group.glob("*/eval.json"))
    for run in runs:
        folder = RunFolder(run)
        if not folder.traces_file.is_file() or column not in folder.traces_file.open().readline().split(","):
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


def print_table(first: str, columns: list[str], groups: list[Path], column: str, analyse, cells) -> None:
    """A row per group with evaluated seeds (traces holding ``column``): its name, seeds, both
    prediction rates, then ``cells`` of the seeds' ``analyse`` results."""
    header = [first, "seeds", "prediction rate: episode mean / step mean", *columns]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for group in groups:
        runs = evaluated_runs(group, column)
        if runs:
            print("| " + " | ".join([group.name, str(len(runs)), rates(runs), *cells([analyse(run) for run in runs])]) + " |")


def obstacle_cells(analyses: list[dict]) -> list[str]:
    decided = [a["decided_in"]["pearson_distance_vs_predict"] for a in analyses]
    perceived = [a["perceived"]["pearson_distance_vs_predict"] for a in analyses]
    per_seed = ", ".join(f"{d:+.2f} / {p:+.2f}" for d, p in zip(decided, perceived) if d is not None)
    return [cell(decided), cell(perceived), per_seed]


def paired_cells(analyses: list[dict], first: str, second: str) -> list[str]:
    """For each pairing, ``first / second`` as means over seeds, then per seed."""
    columns = []
    for when in ("decided_in", "perceived"):
        a = [analysis[when][first] for analysis in analyses]
        b = [analysis[when][second] for analysis in analyses]
        columns.append(f"{np.mean(a):.2f} / {np.mean(b):.2f} (per seed: "
                       + ", ".join(f"{x:.2f} / {y:.2f}" for x, y in zip(a, b)) + ")")
    return columns


def door_cells(analyses: list[dict]) -> list[str]:
    return paired_cells(analyses, "observe_rate_at_or_next_to_doors", "observe_rate_inside_rooms")


def monster_cells(analyses: list[dict]) -> list[str]:
    share = np.mean([a["decided_in"]["share_in_view"] for a in analyses])
    return [f"{share:.2f}", *paired_cells(analyses, "prediction_rate_in_view", "prediction_rate_none_in_view"),
            cell([a["decided_in"]["pearson_distance_vs_predict"] for a in analyses])]


def main() -> None:
    print_table("Dynamic-Obstacles fork", ["Pearson r, distance vs predicting: state decided in, mean [95% CI]",
                                           "the same: state perceived", "per seed (decided in / perceived)"],
                GROUPS, "next_obstacle_distance", obstacle_analysis, obstacle_cells)
    print()
    print_table("MultiRoom N4-S5 fork", ["observe rate at or next to a door / inside rooms: state decided in",
                                         "the same: state perceived"], DOOR_GROUPS, "next_door_distance", door_analysis,
                door_cells)
    print()
    print_table("ViZDoom fork", ["steps with a monster on screen",
                                 "prediction rate, a monster on screen / none: state decided in",
                                 "the same: state perceived",
                                 "Pearson r, nearest monster's distance vs predicting (monster on screen, decided in)"],
                MONSTER_GROUPS, "next_monsters_in_view", monster_analysis, monster_cells)


if __name__ == "__main__":
    main()
