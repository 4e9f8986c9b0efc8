"""Paper section 3.2: MultiRoom N4-S5 (four rooms) and N6-S6.

Trains (one seed each) the two-stream agent with lam = 0 and with two lam > 0 switched on once the
rolling success rate reaches 0.8, evaluates each on 100 episodes with fixed seeds, and reports the
observe rate at and next to doors (door distance <= 1) against inside rooms.

Plain PPO does not solve MultiRoom, so with ``--curriculum`` the agent first learns 2 rooms, then
3, and so on up to the layout's count, moving on once the rolling success rate over 100 episodes
reaches 0.8 (``TrainConfig.curriculum``); room size, the step limit per room (20) and ``--steps``
(over all stages) stay as they are. The bonus switches on only in the last stage.

``--cost-form penalty`` charges every step ``lam`` times its energy over the dearest energy (``lam``
for observing, ``lam / 2`` for predicting at ``k = 2``) instead of paying ``lam`` for each
prediction: the operation reward then falls, not grows, with the episode's length, so a gate that
predicts until the time limit gains nothing by it. The pathways differ by ``lam / 2`` a step, half
the bonus form's difference at the same ``lam``.

    python benchmarks/reproduce/multiroom.py --layout N4-S5 --steps 150000
    python benchmarks/reproduce/multiroom.py --layout N4-S5 --curriculum --steps 450000
    python benchmarks/reproduce/multiroom.py --layout N4-S5 --curriculum --steps 450000 --cost-form penalty --lams 0.01 0.02
"""

from __future__ import annotations

import argparse
import dataclasses

import gymnasium as gym
import numpy as np

from _common import lam_experiments, run_experiments, write_analysis
from opcost_gym.experiment import TrainConfig, prediction_rate_by, read_traces

PAPER = "Fig. 3.5/3.6: goal reached; predicts inside rooms, observes at doors"


def door_analysis(run) -> dict:
    """The observe rate at or next to doors (door distance <= 1) against inside rooms: in the state
    each decision was taken in (before the step), and in the state it observed or predicted (after)."""
    rows = read_traces(run)
    observed = np.array([row["observed"] for row in rows])
    analysis = {}
    for when, key in (("decided_in", "door_distance"), ("perceived", "next_door_distance")):
        near = np.array([row[key] <= 1 for row in rows])
        analysis[when] = {
            "observe_rate_at_or_next_to_doors": float(observed[near].mean()) if near.any() else None,
            "observe_rate_inside_rooms": float(observed[~near].mean()) if (~near).any() else None,
            "steps_at_or_next_to_doors": int(near.sum()),
            "steps_inside_rooms": int((~near).sum()),
            "prediction_rate_by_door_distance": prediction_rate_by(rows, lambda row, key=key: int(row[key])),
        }
    return analysis


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layout", choices=["N4-S5", "N6-S6"], default="N4-S5")
    parser.add_argument("--steps", type=int, default=150_000)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--lams", type=float, nargs="+", default=[0.005, 0.01])
    parser.add_argument("--curriculum", action="store_true", help="learn 2, 3, ... rooms first")
    parser.add_argument("--cost-form", default="bonus", help="bonus (the paper's) or penalty")
    args = parser.parse_args()

    env_id = f"OpCost-MiniGrid-MultiRoom-{args.layout}-v0"
    slug = f"multiroom_{args.layout.lower().replace('-', '')}"
    base = TrainConfig(env_id, steps=args.steps, n_envs=16, bonus_after=0.8, cost_form=args.cost_form,
                       checkpoint_every=20_000)
    if args.curriculum:
        rooms = gym.spec(env_id).kwargs["n_rooms"]
        base = dataclasses.replace(base, curriculum=[{"n_rooms": n} for n in range(2, rooms)])
        method = f"OpCostPPO, room curriculum {'→'.join(str(n) for n in range(2, rooms + 1))}"
        experiments = lam_experiments(base, args.lams, PAPER, method=method, series="curriculum")
    else:
        experiments = lam_experiments(base, args.lams, PAPER)
    run_experiments(slug, experiments, args.episodes)
    write_analysis(slug, experiments, door_analysis, "door_analysis.json")


if __name__ == "__main__":
    main()
