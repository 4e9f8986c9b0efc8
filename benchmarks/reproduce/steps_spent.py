"""How the Dynamic-Obstacles agents spend their steps: forward moves and turns, the turns beyond the
fewest that reach the same heading between two forward moves (turning in place), and which steps
observe. A prediction budget counts a share of steps, so it can be met by adding predicted steps that
go nowhere; this shows where the extra steps of the 0.75 forks go.

Each row is a setting of seed runs (the bases, the learned gate's forks, the coin and periodic forks
trained as long), a cell the mean over seeds (worst to best), from the traces of each run's
evaluation (evaluated again where they are missing: the same episodes, so ``eval.json`` keeps its
values).

    python benchmarks/reproduce/steps_spent.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from seeds_analyses import RESULTS, print_table

from opcost_gym.experiment import RunFolder, read_traces
from opcost_gym.experiment.frontier import energy_per_success

SEEDS = RESULTS / "dynamic_obstacles_seeds"
FORKS = SEEDS / "forks_predloss"
GROUPS = [SEEDS / "base_held_predloss",
          *(FORKS / name for name in ("charge_target0.5_300k_anneal", "random_gate_target0.5_300k_anneal",
                                      "charge_target0.75_300k_anneal", "charge_target0.75_450k_anneal",
                                      "random_gate_target0.75_450k_anneal", "periodic_gate_target0.75_450k_anneal",
                                      "charge_target0.75_600k_anneal"))]
LEFT, RIGHT, FORWARD = 0, 1, 2  # MiniGrid's actions


def extra_turns(actions: list[int]) -> int:
    """The turns of ``actions`` (one episode's) beyond the fewest that give the same heading before each
    forward move and at the end: ``left, right`` is two, ``left, left, left`` (one right) two."""
    extra, lefts, rights = 0, 0, 0
    for action in [*actions, FORWARD]:
        if action == FORWARD:
            net = (rights - lefts) % 4
            extra += lefts + rights - min(net, 4 - net)
            lefts = rights = 0
        else:
            lefts += action == LEFT
            rights += action == RIGHT
    return extra


def steps_analysis(run: Path) -> dict:
    rows = read_traces(run)
    episodes: dict[int, list[dict]] = {}
    for row in rows:
        episodes.setdefault(row["episode"], []).append(row)
    actions = np.array([row["action"] for row in rows])
    observed = np.array([row["observed"] for row in rows], dtype=bool)
    forward = actions == FORWARD
    n = len(episodes)
    return {"steps": len(rows) / n, "forward": forward.sum() / n, "turns": (~forward).sum() / n,
            "extra_turns": sum(extra_turns([row["action"] for row in steps]) for steps in episodes.values()) / n,
            "observations": observed.sum() / n,
            "forward_when_observed": forward[observed].mean() if observed.any() else None,
            "forward_when_predicted": forward[~observed].mean() if (~observed).any() else None,
            "energy_per_success": energy_per_success(RunFolder(run).read_eval())}


KEYS = ["steps", "forward", "turns", "extra_turns", "observations", "forward_when_observed",
        "forward_when_predicted", "energy_per_success"]


def steps_cells(analyses: list[dict]) -> list[str]:
    cells = []
    for key in KEYS:
        values = [a[key] for a in analyses if a[key] is not None]
        digits = 2 if key.startswith("forward_when") else 1
        cells.append(f"{np.mean(values):.{digits}f} ({min(values):.{digits}f} to {max(values):.{digits}f})"
                     if values else "n/a")
    return cells


def main() -> None:
    print_table("setting", ["steps an episode", "forward moves", "turns", "turns beyond the fewest",
                            "observations an episode", "observed steps that move forward",
                            "predicted steps that move forward", "energy per success"],
                GROUPS, "action", steps_analysis, steps_cells)


if __name__ == "__main__":
    main()
