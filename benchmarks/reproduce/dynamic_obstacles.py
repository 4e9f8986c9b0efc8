"""Paper section 3.1: Dynamic-Obstacles 8x8, and the questions the paper leaves open.

Trains (one seed each) the two-stream agent with lam = 0 and two lam > 0 switched on once the rolling
success rate reaches 0.8; single-stream RecurrentPPO at the same lam; the asynchronous setting
(observing takes k = 2 ticks) with lam = 0; and a random gate at each learned gate's prediction rate.
Evaluates each on 100 episodes with fixed seeds and writes rows, figures and the obstacle-distance
analysis under benchmarks/results/dynamic_obstacles/.

With ``--prediction-coef C`` it trains only the two-stream agent, at lam = 0 and the two lam, with
the latent-prediction loss weighted C (``TrainConfig.prediction_coef``: the predictor learns the
encoding of the next observation instead of learning through the return only, as in the paper).

    python benchmarks/reproduce/dynamic_obstacles.py --steps 150000
    python benchmarks/reproduce/dynamic_obstacles.py --prediction-coef 1 --lams 0.015 0.02
    python benchmarks/reproduce/dynamic_obstacles.py --prediction-coef 1 --cost-form penalty --lams 0.02 0.03
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from _common import Experiment, lam_experiments, run_experiments, write_analysis
from opcost_gym.experiment import TrainConfig, prediction_rate_by, read_traces

ENV_ID = "OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0"
PAPER = "Fig. 3.3: about half the observations replaced by predictions, goal still reached"
SLUG = "dynamic_obstacles"


def obstacle_analysis(run) -> dict:
    """Prediction rate per distance to the nearest obstacle, and their correlation over steps: in the
    state each decision was taken in (before the step), and in the state it observed or predicted
    (after the step)."""
    rows = read_traces(run)
    predicted = 1 - np.array([row["observed"] for row in rows])
    analysis = {}
    for when, key in (("decided_in", "obstacle_distance"), ("perceived", "next_obstacle_distance")):
        distance = np.array([row[key] for row in rows])
        correlation = float(np.corrcoef(distance, predicted)[0, 1]) if predicted.std() > 0 else None
        analysis[when] = {"per_distance": prediction_rate_by(rows, lambda row, key=key: int(row[key])),
                          "pearson_distance_vs_predict": correlation}
    return analysis


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=150_000)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--lams", type=float, nargs=2, default=[0.01, 0.02])
    parser.add_argument("--cost-form", default="bonus")
    parser.add_argument("--prediction-coef", type=float, default=0.0)
    args = parser.parse_args()

    base = TrainConfig(ENV_ID, steps=args.steps, n_envs=16, bonus_after=0.8, cost_form=args.cost_form,
                       checkpoint_every=20_000)
    if args.prediction_coef:
        base = dataclasses.replace(base, prediction_coef=args.prediction_coef)
        experiments = lam_experiments(base, args.lams, PAPER, method=f"OpCostPPO + prediction loss ({args.prediction_coef:g})",
                                      series="predloss")
        run_experiments(SLUG, experiments, args.episodes)
        write_analysis(SLUG, experiments, obstacle_analysis, "obstacle_analysis.json")
        return
    high = args.lams[1]
    experiments = lam_experiments(base, args.lams, PAPER) + [
        Experiment(f"recurrentppo_lam{high:g}", "RecurrentPPO (single stream)",
                   dataclasses.replace(base, lam=high, algo="recurrent-ppo"), "not in the paper"),
        Experiment("async_k2_lam0", "OpCostPPO, asynchronous k=2", dataclasses.replace(base, lam=0.0, bonus_after=None,
                   asynchronous=True), "not in the paper (its future work)"),
    ]
    rows = {row["run"]: row for row in run_experiments(SLUG, experiments, args.episodes)}
    for lam in args.lams:  # the observational-dropout baseline at each learned gate's prediction rate
        rate = round(rows[f"results/{SLUG}/opcost_lam{lam:g}"]["prediction_rate"]["mean"], 2)
        experiments.append(Experiment(f"random_gate_p{rate:g}", f"random gate (p = {rate:g})",
                                      dataclasses.replace(base, lam=0.0, bonus_after=None, random_gate=rate),
                                      "not in the paper"))
    run_experiments(SLUG, experiments, args.episodes)
    write_analysis(SLUG, experiments, obstacle_analysis, "obstacle_analysis.json")


if __name__ == "__main__":
    main()
