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
from opcost_gym.experiment import RunFolder, evaluate, read_traces
from opcost_gym.experiment.seeds import over_seeds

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
    interval = "n/a" if stats["low"] is None else f"{stats['low']:+.2f}, {stats['high']:+.2f}"
    return f"{stats['mean']:+.2f} [{interval}]"


def rates(runs: list[Path]) -> str:
    episode = [RunFolder(run).read_eval()["prediction_rate"]["mean"] for run in runs]
    steps = [1 - np.mean([row["observed"] for row in read_traces(run)]) for run in runs]
    return f"{np.mean(episode):.2f} / {np.mean(steps):.2f}"


def main() -> None:
    print("| Dynamic-Obstacles fork | seeds | prediction rate: episode mean / step mean | Pearson r, distance vs predicting: "
          "state decided in, mean [95% CI] | the same: state perceived | per seed (decided in / perceived) |")
    print("|---|---|---|---|---|---|")
    for group in GROUPS:
        runs = evaluated_runs(group)
        if not runs:
            continue
        analyses = [obstacle_analysis(run) for run in runs]
        decided = [a["decided_in"]["pearson_distance_vs_predict"] for a in analyses]
        perceived = [a["perceived"]["pearson_distance_vs_predict"] for a in analyses]
        per_seed = ", ".join(f"{d:+.2f} / {p:+.2f}" for d, p in zip(decided, perceived) if d is not None)
        print(f"| {group.name} | {len(runs)} | {rates(runs)} | {cell(decided)} | {cell(perceived)} | {per_seed} |")
    print()
    print("| MultiRoom N4-S5 fork | seeds | prediction rate: episode mean / step mean | observe rate at or next to a door "
          "/ inside rooms: state decided in | the same: state perceived |")
    print("|---|---|---|---|---|")
    for group in DOOR_GROUPS:
        runs = evaluated_runs(group)
        if not runs:
            continue
        analyses = [door_analysis(run) for run in runs]
        columns = []
        for when in ("decided_in", "perceived"):
            doors = [a[when]["observe_rate_at_or_next_to_doors"] for a in analyses]
            rooms = [a[when]["observe_rate_inside_rooms"] for a in analyses]
            columns.append(f"{np.mean(doors):.2f} / {np.mean(rooms):.2f} (per seed: "
                           + ", ".join(f"{d:.2f} / {r:.2f}" for d, r in zip(doors, rooms)) + ")")
        print(f"| {group.name} | {len(runs)} | {rates(runs)} | {columns[0]} | {columns[1]} |")


if __name__ == "__main__":
    main()
